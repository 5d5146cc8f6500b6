"""map_optimizer_node: placeholder until the map-optimizer issue lands."""

from __future__ import annotations

import sys


def main(args: list[str] | None = None) -> None:
    sys.stderr.write("map_optimizer_node: not implemented yet (the gaussian map optimizer comes with its own issue)\n")
    raise SystemExit(1)


if __name__ == "__main__":
    main()
