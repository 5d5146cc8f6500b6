"""Benchmark: generating a simulated recording (`super4dr simulate`), radar + 320x240 camera, in one process.

    python bench/bench_simulate.py [--scene street] [--seconds 30] [--out out/bench/simulate.json]

The numba kernels are compiled (and cached on disk) on first use: a 1 s warm-up recording is timed apart, so the
main number is the steady generation time; the target is 30 s of street with images in under 60 s on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from super4dr_core.config import from_dict  # noqa: E402
from super4dr_core.sim.config import SimConfig  # noqa: E402
from super4dr_core.sim.record import record  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default="street")
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--out", type=Path, default=Path("out/bench/simulate.json"))
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="super4dr_bench_sim_"))
    try:
        t0 = time.perf_counter()
        record(from_dict(SimConfig, {"scene": args.scene, "seconds": 1.0}), tmp / "warmup")
        warmup = time.perf_counter() - t0
        rec = record(from_dict(SimConfig, {"scene": args.scene, "seconds": args.seconds}), tmp / "rec")
        size_mb = sum(f.stat().st_size for f in rec.path.iterdir()) / 1e6
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    result = {"scene": args.scene, "simulated_s": args.seconds, "elapsed_s": round(rec.elapsed_s, 2),
              "warmup_1s_elapsed_s": round(warmup, 2), "scans": rec.scans, "images": rec.images,
              "reference_points": rec.reference_points, "recording_mb": round(size_mb, 1),
              "target_s": 60.0, "meets_target": rec.elapsed_s < 60.0}
    print(f"simulate {args.scene} {args.seconds:.0f} s: {rec.elapsed_s:.1f} s ({rec.scans} scans, {rec.images} "
          f"images 320x240, {rec.reference_points} reference points, {size_mb:.0f} MB); first 1 s incl. "
          f"numba compile/cache load: {warmup:.1f} s; target < 60 s: {'met' if result['meets_target'] else 'MISSED'}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2))
    return 0 if result["meets_target"] else 1


if __name__ == "__main__":
    sys.exit(main())
