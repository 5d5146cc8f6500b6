"""What `make setup` installs: console scripts, ament index, lib/ shims, share/; and core purity."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from conftest import ROOT
from proc_helpers import exe, run

PREFIX = Path(sys.prefix)


def test_console_scripts_and_ros2_run_layout():
    for name in ("odom_node", "map_optimizer_node", "super4dr"):
        exe(name)
    for name in ("odom_node", "map_optimizer_node"):
        shim = PREFIX / "lib" / "super4dr_ros" / name
        assert shim.exists() and os.access(shim, os.X_OK), shim


def test_ament_index_knows_the_package():
    code = ("from ament_index_python.packages import get_package_share_directory as g, get_package_prefix as p;"
            "print(g('super4dr_ros')); print(p('super4dr_ros'))")
    env = dict(os.environ, AMENT_PREFIX_PATH=str(PREFIX))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr
    share = Path(r.stdout.split()[0])
    assert (share / "package.xml").exists() and (share / "config" / "odom_node.yaml").exists()
    assert (share / "launch" / "super4dr.launch.py").exists()
    import ast  # launch_ros is not on PyPI: parse the launch file and check what it starts

    launch = (share / "launch" / "super4dr.launch.py").read_text()
    ast.parse(launch)
    for needle in ('executable="odom_node"', 'executable="map_optimizer_node"', '"rviz", "super4dr.rviz"',
                   # the map optimizer gathers odom_node's static points, as make demo does
                   'MAP_INPUT = [("radar/points", "radar/static_points")]'):
        assert needle in launch, needle
    assert launch.count("remappings=MAP_INPUT") == launch.count('executable="map_optimizer_node"')
    assert (share / "config" / "fastdds_loopback.xml").exists()


def test_map_optimizer_parameter_file_and_rviz_config_are_installed_and_valid():
    import yaml

    from super4dr_core.config import load_yaml
    from super4dr_ros.config import MapNodeConfig

    share = PREFIX / "share" / "super4dr_ros"
    cfg = load_yaml(MapNodeConfig, share / "config" / "map_optimizer.yaml")
    assert cfg.optimizer.strategy == "radar" and cfg.keyframes.min_distance_m == 1.0
    rviz = yaml.safe_load((share / "rviz" / "super4dr.rviz").read_text())
    topics = {d.get("Topic", {}).get("Value") for d in rviz["Visualization Manager"]["Displays"]}
    assert {"/odom", "/path", "/map", "/super4dr_map_optimizer/optimized_map"} <= topics


def test_map_optimizer_node_reports_a_bad_parameter_in_one_line(tmp_path):
    r = run([str(PREFIX / "lib" / "super4dr_ros" / "map_optimizer_node"), "--ros-args",
             "-p", "optimizer.strategy:=fancy", "-p", f"spool_dir:={tmp_path / 'spool'}"], timeout=60)
    assert r.returncode == 2 and "strategy must be 'radar' or 'vanilla'" in (r.stderr + r.stdout)


def test_core_never_imports_rclpy():
    """Every super4dr_core and msg_adapters module imports with rclpy, the ROS message packages and super4dr_ros
    made unimportable, and none names them in an import anywhere (a function-level import included)."""
    import ast

    files = [p for d in ("super4dr_core", "msg_adapters") for p in (ROOT / d).rglob("*.py")]
    mods = [p.relative_to(ROOT).with_suffix("").as_posix().replace("/", ".") for p in files
            if p.name != "__init__.py"]
    banned = ("rclpy", "sensor_msgs", "nav_msgs", "std_msgs", "geometry_msgs", "super4dr_ros")
    code = "import importlib, sys\n" + "".join(f"sys.modules[{b!r}] = None\n" for b in banned) + \
        "".join(f"importlib.import_module({m!r})\n" for m in mods)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    for path in files:
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            bad = [n for n in names if n.split(".")[0] in banned]
            assert not bad, f"{path.relative_to(ROOT)}:{node.lineno} imports {bad}"


def test_no_import_cycle_between_the_core_folders():
    """super4dr_core's folders (odometry, mapping, eval, io, sim) and top-level modules (pipeline, warmup, cli, ...)
    as units, an edge for every import statement between two of them (function-level ones included): no cycle,
    so the layers read top-down."""
    import ast

    core = ROOT / "super4dr_core"

    def unit(module: str) -> str | None:
        parts = module.split(".")
        if parts[0] != "super4dr_core" or len(parts) < 2:
            return None
        return parts[1]

    edges: dict[str, dict[str, str]] = {}
    for path in core.rglob("*.py"):
        rel = path.relative_to(ROOT).with_suffix("").parts  # ("super4dr_core", unit, ...)
        if rel[1:] == ("__init__",):
            continue
        src = rel[1]
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            for name in names:
                dst = unit(name)
                if dst and dst != src and ((core / dst).is_dir() or (core / f"{dst}.py").exists()):
                    edges.setdefault(src, {}).setdefault(dst, f"{path.relative_to(ROOT)}:{node.lineno}")

    def path_to(a: str, b: str, seen: set[str]) -> list[str] | None:
        if a == b:
            return [b]
        seen.add(a)
        for c in edges.get(a, {}):
            if c not in seen and (rest := path_to(c, b, seen)) is not None:
                return [a, *rest]
        return None

    for a, outs in edges.items():
        for b, where in outs.items():
            back = path_to(b, a, set())
            assert back is None, f"import cycle {a} -> {' -> '.join(back)} (first edge at {where})"


def test_package_xml_declares_runtime_dependencies():
    xml = (ROOT / "package.xml").read_text()
    assert '<package format="3">' in xml
    for dep in ("rclpy", "sensor_msgs", "nav_msgs", "geometry_msgs", "std_srvs", "diagnostic_msgs", "python3-numpy"):
        assert f"<exec_depend>{dep}</exec_depend>" in xml


def test_ros2_run_shim_starts_the_node():
    """`ros2 run super4dr_ros odom_node` executes <prefix>/lib/super4dr_ros/odom_node: it must reach the node
    (here it stops at once on a bad parameter, with the node's own message)."""
    shim = PREFIX / "lib" / "super4dr_ros" / "odom_node"
    r = run([str(shim), "--ros-args", "-p", "registration.local_map_scans:=0"], timeout=60)
    assert r.returncode == 2, r.stdout + r.stderr
    assert "registration.local_map_scans must be in [1, inf], got 0" in r.stdout + r.stderr


def test_colcon_build_installs_the_nodes_for_ros2_run_and_the_tool_on_path(tmp_path):
    """The package built by colcon (as in a ROS workspace) into a temporary workspace: the nodes, and only they,
    in lib/super4dr_ros (what `ros2 pkg executables` lists), `super4dr` in bin (on PATH once the workspace is
    sourced), package.xml, launch, config and the ament index in share/; the installed shim runs the node."""
    import shutil

    src = tmp_path / "ws" / "src" / "super4dr_ros"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(".venv", ".git", "out", "__pycache__", "build",
                                                              "install", "log", "*.egg-info", ".pytest_cache"))
    r = subprocess.run([str(PREFIX / "bin" / "colcon"), "build"], cwd=tmp_path / "ws", capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    prefix = tmp_path / "ws" / "install" / "super4dr_ros"
    assert sorted(p.name for p in (prefix / "lib" / "super4dr_ros").iterdir()) == ["map_optimizer_node", "odom_node"]
    assert (prefix / "bin" / "super4dr").exists() and os.access(prefix / "bin" / "super4dr", os.X_OK)
    assert "PATH;bin" in (prefix / "share" / "super4dr_ros" / "hook" / "path.dsv").read_text()
    share = prefix / "share" / "super4dr_ros"
    for rel in ("package.xml", "launch/super4dr.launch.py", "config/odom_node.yaml", "config/map_optimizer.yaml"):
        assert (share / rel).exists(), rel
    assert (prefix / "share" / "ament_index" / "resource_index" / "packages" / "super4dr_ros").exists()
    site = next((prefix / "lib").glob("python3*/site-packages"))
    env = dict(os.environ, PYTHONPATH=str(site))
    for name in ("odom_node", "map_optimizer_node"):
        r = subprocess.run([str(prefix / "lib" / "super4dr_ros" / name), "--help"], capture_output=True, text=True,
                           env=env, timeout=60, cwd=tmp_path)
        assert r.returncode == 0 and f"super4dr_ros {name}" in r.stdout, r.stderr
    code = "import super4dr_core, sys; print(super4dr_core.__file__)"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=tmp_path)
    assert r.stdout.startswith(str(site)), r.stdout  # the workspace's own copy


def test_package_xml_declares_the_launch_dependencies():
    xml = (ROOT / "package.xml").read_text()
    for dep in ("launch", "launch_ros", "tf2_ros"):
        assert f"<exec_depend>{dep}</exec_depend>" in xml


def test_function_level_imports_in_the_core_say_what_they_defer():
    """An import inside a function only defers a heavy or optional dependency (torch, OpenCV, rosbags, numba
    kernels, a subcommand's whole stack...), and says which: a `# deferred: ...` comment on its line or above it in
    the function. Anything else is imported at the top, where the import graph is visible."""
    import ast

    missing = []
    for path in (ROOT / "super4dr_core").rglob("*.py"):
        lines = path.read_text().splitlines()
        for fn in ast.walk(ast.parse("\n".join(lines))):
            if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            for node in ast.walk(fn):
                if not isinstance(node, (ast.Import, ast.ImportFrom)):
                    continue
                # on its line, or a comment line above it in the function
                said = any("# deferred:" in line for line in lines[fn.lineno - 1:node.lineno])
                if not said:
                    missing.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert not missing, f"function-level imports without a '# deferred: ...' reason: {sorted(set(missing))}"


def test_readme_links_to_files_that_exist():
    """The README is for users; the measurements live in docs/: every relative link in either resolves."""
    import re

    for doc in [ROOT / "README.md", *(ROOT / "docs").glob("*.md")]:
        for target in re.findall(r"\]\(([^)#:]+)(?:#[^)]*)?\)", doc.read_text()):
            assert (doc.parent / target).exists(), f"{doc.name} links to {target}, which is not there"
    assert len((ROOT / "README.md").read_text().splitlines()) < 400  # a user's guide, not a lab notebook
