"""The package is a correct ament_python package: colcon builds it and puts every node
where `ros2 run sdv <node>` looks; CLIs fail with one clear line on bad input."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
NODES = ["town_sim", "expert", "instruction_encoder", "recorder", "segmenter"]


@pytest.mark.skipif(
    shutil.which("colcon", path=os.path.dirname(sys.executable)) is None, reason="colcon not installed in this environment"
)
def test_colcon_build_installs_nodes_for_ros2_run(tmp_path):
    ws = tmp_path / "ws"
    (ws / "src" / "sdv").mkdir(parents=True)
    for name in (
        "package.xml",
        "setup.py",
        "setup.cfg",
        "resource",
        "config",
        "launch",
        "sdv_base",
        "sdv_sim",
        "sdv_perception",
        "sdv_language",
        "sdv_control",
        "sdv_bench",
    ):
        src = os.path.join(ROOT, name)
        if os.path.isdir(src):
            shutil.copytree(src, ws / "src" / "sdv" / name, ignore=shutil.ignore_patterns("__pycache__"))
        elif os.path.exists(src):
            shutil.copy(src, ws / "src" / "sdv" / name)
    # the graph's messages are a package of their own, built beside sdv (a full install has tf2_msgs)
    shutil.copytree(os.path.join(ROOT, "interfaces", "sdv_interfaces"), ws / "src" / "sdv_interfaces")
    colcon = os.path.join(os.path.dirname(sys.executable), "colcon")
    # the venv is the ROS prefix here: what sourcing /opt/ros/jazzy/setup.bash sets on a full install
    env = dict(os.environ, CMAKE_PREFIX_PATH=sys.prefix, AMENT_PREFIX_PATH=sys.prefix)
    args = ["--cmake-args", f"-DPython3_EXECUTABLE={sys.executable}", "-DBUILD_TESTING=OFF"]
    r = subprocess.run(
        [colcon, "build", "--base-paths", "src", *args], cwd=ws, env=env, capture_output=True, text=True, timeout=300
    )
    assert r.returncode == 0, r.stdout + r.stderr
    lib = ws / "install" / "sdv" / "lib" / "sdv"
    for node in NODES:
        assert (lib / node).is_file() and os.access(lib / node, os.X_OK), node
    assert (ws / "install" / "sdv" / "share" / "ament_index" / "resource_index" / "packages" / "sdv").exists()
    assert (ws / "install" / "sdv" / "share" / "sdv" / "package.xml").exists()
    assert (ws / "install" / "sdv_interfaces" / "share" / "sdv_interfaces" / "msg" / "VehicleControl.msg").exists()
    # the launch file and the params file it shares with sdv-graph are installed
    assert (ws / "install" / "sdv" / "share" / "sdv" / "launch" / "sdv.launch.py").is_file()
    assert (ws / "install" / "sdv" / "share" / "sdv" / "config" / "sdv.yaml").is_file()
    # The installed CLI runs from the workspace and rejects a bad family in one line.
    r = subprocess.run(
        ["sh", "-c", f". {ws}/install/setup.sh && {lib}/sdv-town-map --family nowhere --frames 0"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2 and "unknown town family 'nowhere'" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_town_sim_exits_with_one_line_on_unknown_town():
    exe = os.path.join(os.path.dirname(sys.executable), "town_sim")
    if not os.path.exists(exe):
        pytest.skip("package not pip-installed in this environment")
    from conftest import reserved_domain

    env = dict(os.environ, ROS_DOMAIN_ID=str(reserved_domain(10)), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    r = subprocess.run([exe, "--ros-args", "-p", "town_family:=atlantis"], capture_output=True, text=True, timeout=120, env=env)
    assert r.returncode == 2
    assert "unknown town family 'atlantis'; choose one of dense, sparse" in r.stdout + r.stderr
