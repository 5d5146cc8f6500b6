"""Cold start: kernels compiled at install (`super4dr warm-up`), nodes that advertise before they compile, and a
readiness line the demo and the tests wait for (with the node's log in the error when it does not come).

A fresh install is simulated by an empty NUMBA_CACHE_DIR: numba then finds no compiled kernel, as after
`pip install` without `make setup`'s warm-up. (Start-up times are measured in bench/bench_cold_start.py.)
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from proc_helpers import exe, log_tail, start, stop
from super4dr_ros.procs import NodeNotReady, wait_ready

pytestmark = pytest.mark.timeout(300)


def _env(cache_dir) -> dict[str, str]:
    return {**os.environ, "NUMBA_CACHE_DIR": str(cache_dir)}


def test_warm_up_compiles_once_into_the_cache(tmp_path):
    """Two sets compiled at once in two processes (as `make setup` does, with all three) into one cache."""
    cache = tmp_path / "numba_cache"
    cmd = [exe("super4dr"), "warm-up", "--only", "odometry", "simulator", "--jobs", "2"]
    first = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=_env(cache))
    assert first.returncode == 0, first.stderr
    assert "compiling the odometry kernels" in first.stdout and "compiling the simulator kernels" in first.stdout
    assert any(cache.rglob("*.nbi")), "nothing was written to numba's cache"
    second = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=_env(cache))
    assert second.returncode == 0, second.stderr
    assert "compiling" not in second.stdout and "odometry" in second.stdout  # both loaded from the cache
    assert "simulator" in second.stdout


# in a fresh interpreter of the source tree (a dispatcher keeps every signature any earlier test compiled there):
# warm the odometry set up, then run the odometry pipeline over a recording's scans, and print the signatures that
# were compiled only then
_SIGNATURES_AFTER_WARM_UP = """
import json, sys
from super4dr_core.warmup import kernel_dispatchers, warm_up
from super4dr_core.config import from_dict
from super4dr_core.io.bags import BagReader
from super4dr_core.pipeline import OdometryPipeline, PipelineConfig

def signatures():
    return {k: {str(s) for s in v.signatures} for k, v in kernel_dispatchers("odometry")}

warm_up(["odometry"])
before = signatures()
bag, topic, overrides = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
pipeline = OdometryPipeline(from_dict(PipelineConfig, overrides))
with BagReader(bag) as reader:
    for n, scan in enumerate(reader.radar_scans(topic)):
        pipeline.process(scan)
        if n == 60:
            break
print(json.dumps({k: sorted(v - before.get(k, set())) for k, v in signatures().items() if v - before.get(k, set())}))
"""


def _signatures_compiled_after_warm_up(bag: Path, topic: str, overrides: dict) -> dict:
    done = subprocess.run([sys.executable, "-c", _SIGNATURES_AFTER_WARM_UP, str(bag), topic, json.dumps(overrides)],
                          capture_output=True, text=True, timeout=600, cwd=Path(__file__).parents[1])
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("overrides", [{}, {"registration": {"planar": True}}], ids=["geometric", "planar"])
def test_warm_up_compiles_every_kernel_signature_the_odometry_uses(street_recording, overrides):
    """A kernel signature that only the pipeline's state makes (the local map's read-only window at the fifth scan)
    and that the warm-up missed would compile in the middle of a cold node's run: seconds with no /odom."""
    assert _signatures_compiled_after_warm_up(street_recording(6.0, 3), "/radar/points", overrides) == {}


def test_warm_up_covers_the_learned_odometry_on_real_scans(vod_bag):
    model = Path(__file__).parents[1] / "super4dr_core" / "odometry" / "models" / "vod_xyz.pt"
    assert _signatures_compiled_after_warm_up(vod_bag, "/radar/points", {"model": {"path": str(model)}}) == {}


def test_odom_node_advertises_before_it_compiles_and_says_so(tmp_path, ros_probe):
    """With nothing compiled, the node's topics are in the graph while it compiles; then it logs `ready`."""
    log = tmp_path / "odom.log"
    proc = subprocess.Popen([exe("odom_node"), "--ros-args", "-p", f"output.dir:={tmp_path / 'out'}"],
                            stdout=open(log, "wb"), stderr=subprocess.STDOUT, env=_env(tmp_path / "empty_cache"),
                            start_new_session=True)
    try:
        seen_before_ready = False
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and "; ready" not in log.read_text():
            ros_probe.spin_until(lambda: False, 0.1)
            if ros_probe.node.count_publishers("/odom") > 0 and "; ready" not in log.read_text():
                seen_before_ready = True
            assert proc.poll() is None, log_tail(log)
        text = log.read_text()
        assert "; ready" in text, log_tail(log)
        assert "compiling the odometry kernels" in text
        assert text.index("compiling the odometry kernels") < text.index("; ready")
        assert seen_before_ready, "/odom was only advertised after the kernels were compiled"
        names = {name for name, _ in ros_probe.node.get_service_names_and_types()}
        assert {"/super4dr_odometry/reset", "/super4dr_odometry/save_map"} <= names
    finally:
        stop(proc)


def test_map_optimizer_node_logs_ready(tmp_path):
    log = tmp_path / "map.log"
    proc = start([exe("map_optimizer_node"), "--ros-args", "-p", f"spool_dir:={tmp_path / 'spool'}",
                  "-p", f"output_dir:={tmp_path / 'maps'}"], log)
    try:
        wait_ready(proc, log, "map_optimizer_node", 120)
    finally:
        assert stop(proc) == 0, log_tail(log)


def test_a_node_that_exits_is_reported_with_its_log(tmp_path):
    log = tmp_path / "bad.log"
    proc = start([exe("odom_node"), "--ros-args", "-p", "preprocess.max_range_m:=-5.0"], log)
    try:
        with pytest.raises(NodeNotReady) as err:
            wait_ready(proc, log, "odom_node", 120)
    finally:
        stop(proc)
    message = str(err.value)
    assert "exited with code 2" in message and "max_range_m must be in [0.0, inf], got -5.0" in message  # the cause

