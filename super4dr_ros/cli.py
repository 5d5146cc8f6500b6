"""The installed `super4dr` command: the core's offline commands plus `replay`, which publishes on ROS 2 (the
dispatch lives here so that super4dr_core never imports rclpy)."""

from __future__ import annotations

import argparse
import sys

from super4dr_core import cli as core_cli


def _cmd_replay(args: argparse.Namespace) -> int:
    import rclpy  # here, not at the top: `super4dr --help` and the offline commands start without ROS

    from super4dr_ros.replay import ReplayOptions, replay

    options = ReplayOptions(rate=args.rate, topics=args.topics, start_s=args.start, duration_s=args.duration,
                            loop=args.loop, wait_subscribers_s=args.wait, min_subscribers=args.subscribers,
                            every_topic=args.every_topic)
    rclpy.init()
    try:
        n = replay(args.bag, options, log=lambda m: print(m, file=sys.stderr))
    except KeyboardInterrupt:
        return 130
    finally:
        rclpy.try_shutdown()
    print(f"replayed {n} messages from {args.bag}", file=sys.stderr)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser, sub = core_cli.build_parser()
    r = sub.add_parser("replay", help="publish a recording on ROS 2 at recorded timing")
    r.add_argument("bag", help="rosbag2 directory, .mcap, .db3 or ROS 1 .bag")
    r.add_argument("--rate", type=float, default=1.0, help="playback rate factor")
    r.add_argument("--topics", nargs="+", default=None, help="topics to publish (default: all)")
    r.add_argument("--start", type=float, default=0.0, help="skip the first S seconds")
    r.add_argument("--duration", type=float, default=None, help="play only D seconds")
    r.add_argument("--loop", action="store_true", help="play again and again")
    r.add_argument("--wait", type=float, default=10.0, help="seconds to wait for a subscriber before starting")
    r.add_argument("--subscribers", type=int, default=1,
                   help="start once some topic has this many subscribers (e.g. 2 for two nodes on one topic; 0: "
                        "do not wait)")
    r.add_argument("--every-topic", action="store_true",
                   help="--subscribers on every replayed topic (e.g. two nodes on topics of their own)")
    r.set_defaults(func=_cmd_replay)
    return parser


def main(argv: list[str] | None = None) -> int:
    return core_cli.run(build_parser(), argv)


if __name__ == "__main__":
    sys.exit(main())
