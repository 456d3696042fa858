"""Hardening (issue: every input surface): the shared image and control checks, stale
controls in lockstep, and parameters validated at start and at runtime, each reproducing
a failure that was seen before the fix."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from rclpy.parameter import Parameter as P
from sensor_msgs.msg import Image

from sdv_sim import ros_io


def image(w, h, enc="rgb8", step=None, data=None):
    m = Image()
    m.width, m.height, m.encoding = w, h, enc
    ch = 3 if enc in ("rgb8", "bgr8") else 1
    m.step = w * ch if step is None else step
    m.data = bytes(m.step * h) if data is None else data
    return m


def test_image_checks_refuse_empty_short_and_wrong_length_and_accept_padded_rows():
    for bad, why in (
        (image(0, 0), "empty"),
        (image(10, 0), "empty"),
        (image(0, 5), "empty"),
        (image(10, 4, step=20), "shorter than a row"),
        (image(10, 4, data=bytes(7)), "need 120"),
        (image(4, 4, enc="yuv422"), "unsupported"),
    ):
        with pytest.raises(ValueError, match=why):
            ros_io.image_array(bad)
    rows = np.arange(4 * 32, dtype=np.uint8).reshape(4, 32)  # 10 px of rgb8 (30 bytes) + 2 bytes padding
    a = ros_io.image_array(image(10, 4, step=32, data=rows.tobytes()))
    assert a.shape == (4, 10, 3) and (a.reshape(4, 30) == rows[:, :30]).all()
    depth = np.linspace(0, 50, 4 * 6, dtype=np.float32).reshape(4, 6)
    padded = np.zeros((4, 8), np.float32)
    padded[:, :6] = depth
    d = ros_io.image_array(image(6, 4, enc="32FC1", step=32, data=padded.tobytes()))
    assert (d == depth).all()


def test_control_is_typed_and_round_trips():
    c = ros_io.control_msg(0.1, 0.5, 0.0, ros_io.stamp_of(3.2))
    assert ros_io.parse_control(c) == pytest.approx((0.1, 0.5, 0.0))
    assert ros_io.stamp_ns(c.header.stamp) == 3_200_000_000 and c.header.frame_id == "base_link"


def test_segmenter_survives_an_empty_image(ros_context):
    from sdv_perception.segmenter_node import SegmenterNode

    ctx, _ = ros_context
    node = SegmenterNode(context=ctx)
    try:
        node._on_image(image(0, 0))
        node._on_image(image(200, 0))
        assert node.rejected == 2
        node._on_image(image(200, 88))
        assert node.processed == 1
    finally:
        node.destroy_node()


def test_a_stale_control_is_counted_but_never_held(ros_context):
    from sdv_sim.sim_node import TownSimNode

    ctx, _ = ros_context
    sim = TownSimNode(context=ctx, parameter_overrides=[P("camera_width", value=64), P("camera_height", value=32)])
    try:
        stale = ros_io.control_msg(0.0, 1.0, 0.0, ros_io.stamp_of(123.0))  # full throttle, wrong frame
        sim._on_control(stale)
        assert sim._stale == 1 and sim._control == (0.0, 0.0, 1.0)  # still braking
        sim._answered = True
        sim._published_wall -= 10.0
        sim._watchdog()  # timeout: holds the brake
        assert sim.obs.speed < 0.05 and sim._control == (0.0, 0.0, 1.0)
    finally:
        sim.destroy_node()


@pytest.mark.parametrize(
    "name, value, why",
    [
        ("mode", "bogus", "unknown mode"),
        ("sensor_qos", "anything", "unknown sensor_qos"),
        ("lockstep_timeout_s", -1.0, "positive"),
        ("max_frames", -5, "non-negative"),
        ("real_time_factor", 0.0, "positive"),
    ],
)
def test_sim_parameters_are_checked_at_start_and_at_runtime(ros_context, name, value, why):
    from sdv_sim.sim_node import TownSimNode

    ctx, _ = ros_context
    with pytest.raises(ValueError, match=why):
        TownSimNode(
            context=ctx, parameter_overrides=[P("camera_width", value=64), P("camera_height", value=32), P(name, value=value)]
        )
    sim = TownSimNode(context=ctx, parameter_overrides=[P("camera_width", value=64), P("camera_height", value=32)])
    try:
        if name == "sensor_qos":  # read at start: fixed after it
            res = sim.set_parameters([P(name, value="reliable")])[0]
            assert not res.successful and "read-only" in res.reason
            return
        res = sim.set_parameters([P(name, value=value)])[0]
        assert not res.successful and why in res.reason
    finally:
        sim.destroy_node()


@pytest.mark.parametrize(
    "node, name, bad, good",
    [
        ("sdv_control.expert_node:ExpertNode", "behaviour", "cautous", "cautious"),
        ("sdv_bench.data.recorder_node:RecorderNode", "storage", "mcpa", "sqlite3"),
    ],
)
def test_string_options_are_checked_so_a_typo_never_falls_back(ros_context, tmp_path, node, name, bad, good):
    import importlib

    ctx, _ = ros_context
    mod, cls = node.split(":")
    Node = getattr(importlib.import_module(mod), cls)
    base = [P("output_dir", value=str(tmp_path))] if cls == "RecorderNode" else []
    with pytest.raises(ValueError, match=f"{name} '{bad}' is not one of"):
        Node(context=ctx, parameter_overrides=base + [P(name, value=bad)])
    n = Node(context=ctx, parameter_overrides=base)
    try:
        r = n.set_parameters([P(name, value=bad)])[0]
        assert not r.successful and "is not one of" in r.reason and n.get_parameter(name).value != bad
        assert n.set_parameters([P(name, value=good)])[0].successful
    finally:
        n.destroy_node()


@pytest.mark.parametrize(
    "node, name, value",
    [
        ("sdv_sim.sim_node:TownSimNode", "camera_width", 320),
        ("sdv_sim.sim_node:TownSimNode", "renderer", "egl"),
        ("sdv_perception.segmenter_node:SegmenterNode", "threads", 2),
        ("sdv_control.policy.runtime.policy_node:PolicyNode", "longitudinal", "direct"),
        ("sdv_control.policy.runtime.policy_node:PolicyNode", "decision", "network"),
    ],
)
def test_parameters_read_at_start_are_read_only(ros_context, node, name, value):
    import importlib

    ctx, _ = ros_context
    mod, cls = node.split(":")
    Node = getattr(importlib.import_module(mod), cls)
    base = [P("camera_width", value=64), P("camera_height", value=32)] if cls == "TownSimNode" else []
    n = Node(context=ctx, parameter_overrides=base)
    try:
        old = n.get_parameter(name).value
        r = n.set_parameters([P(name, value=value)])[0]
        assert not r.successful and "read-only" in r.reason and n.get_parameter(name).value == old
    finally:
        n.destroy_node()


@pytest.mark.parametrize("name, value", [("frame_period_s", 0.0), ("threads", 0)])
def test_segmenter_parameters_are_checked(ros_context, name, value):
    from rclpy.exceptions import InvalidParameterValueException

    from sdv_perception.segmenter_node import SegmenterNode

    ctx, _ = ros_context
    with pytest.raises((ValueError, InvalidParameterValueException), match=name):
        SegmenterNode(context=ctx, parameter_overrides=[P(name, value=value)])
    node = SegmenterNode(context=ctx)
    try:
        assert not node.set_parameters([P(name, value=value)])[0].successful
    finally:
        node.destroy_node()


def test_a_wrongly_typed_parameter_is_one_line():
    exe = os.path.join(os.path.dirname(sys.executable), "town_sim")
    if not os.path.exists(exe):
        pytest.skip("package not pip-installed in this environment")
    from conftest import reserved_domain

    env = dict(os.environ, ROS_DOMAIN_ID=str(reserved_domain(8)), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    r = subprocess.run([exe, "--ros-args", "-p", "town_seed:=abc"], capture_output=True, text=True, timeout=60, env=env)
    out = (r.stdout + r.stderr).strip().splitlines()
    assert r.returncode == 2 and len(out) == 1 and "town_seed" in out[0], out


@pytest.mark.parametrize("damage", ["insert", "overwrite"])
def test_a_bag_with_garbage_in_the_middle_is_skipped_whole_and_not_replayed(tmp_path, damage):
    import shutil
    from pathlib import Path

    from sdv_data.dataset import BagDataset

    root = Path(__file__).resolve().parent.parent / "bags" / "sample"
    src = sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))[0]
    bag = tmp_path / "bags" / src.name
    shutil.copytree(src, bag)
    mcap = next(bag.glob("*.mcap"))
    data = bytearray(mcap.read_bytes())
    mid = len(data) // 2
    junk = np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8).tobytes()
    data = data[:mid] + junk + data[mid:] if damage == "insert" else data[:mid] + junk + data[mid + 4096 :]
    mcap.write_bytes(bytes(data))
    ds = BagDataset(tmp_path / "bags")
    assert len(ds.episodes) == 0 and len(ds.skipped) == 1, (len(ds), ds.skipped)
    exe = os.path.join(os.path.dirname(sys.executable), "sdv-replay")
    if os.path.exists(exe):
        r = subprocess.run([exe, str(bag), "--fast"], capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and str(bag) in r.stderr, r.stderr


@pytest.mark.parametrize("loader", ["encoder", "segmenter", "modelv1", "modelv1_nlp"])
def test_no_checkpoint_loader_runs_a_pickled_payload(tmp_path, loader):
    import torch

    class Payload:
        def __reduce__(self):
            return (os.system, (f"touch {tmp_path / 'pwned'}",))

    path = tmp_path / "evil.pt"
    fmt = {
        "encoder": "sdv-instruction-encoder/1",
        "segmenter": "sdv-segmenter/1",
        "modelv1": "sdv-modelv1/1",
        "modelv1_nlp": "sdv-modelv1-nlp/1",
    }[loader]
    torch.save({"format": fmt, "x": Payload()}, path)
    if loader == "encoder":
        from sdv_language.encoder import load
    elif loader == "segmenter":
        from sdv_perception.checkpoint import load
    elif loader == "modelv1":
        from sdv_control.policy.network.modelv1 import load
    else:
        from sdv_control.policy.network.modelv1_text import load_nlp as load
    with pytest.raises(ValueError):
        load(str(path))
    assert not (tmp_path / "pwned").exists()


def test_an_instruction_flood_is_answered_and_changes_nothing(ros_context):
    import json
    import time

    from conftest import spin_until
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    from sdv_language.encoder_node import InstructionEncoderNode

    ctx, _ = ros_context
    node = InstructionEncoderNode(context=ctx)
    client = Node("flooder", context=ctx)
    pub = client.create_publisher(
        String,
        "instruction/text",
        QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL),
    )
    status: list[dict] = []
    client.create_subscription(
        String,
        "instruction/status",
        lambda m: status.append(json.loads(m.data)),
        QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE),
    )
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    ex.add_node(client)
    try:
        spin_until(ex, lambda: pub.get_subscription_count() > 0, timeout=5.0)
        pub.publish(String(data="turn left at the next junction"))
        assert spin_until(ex, lambda: len(status) >= 1, timeout=5.0)
        for _i in range(60):
            pub.publish(String(data="turn right at the light"))
        assert spin_until(ex, lambda: len(status) >= 61, timeout=10.0), len(status)
        many = [s for s in status[1:] if not s["ok"] and "too many" in s["reason"]]
        assert len(many) >= 45 and node.dropped == len(many)  # every one answered
        pub.publish(String(data="x" * 5000))
        assert spin_until(ex, lambda: len(status) >= 62, timeout=5.0)
        time.sleep(1.1)
        pub.publish(String(data="drive straight at the light"))
        assert spin_until(ex, lambda: node.current == "drive straight at the light", timeout=5.0)
    finally:
        ex.shutdown()
        node.destroy_node()
        client.destroy_node()


def test_collect_refuses_a_non_positive_budget_and_stops_at_the_budget(tmp_path, capsys):
    from sdv_bench.data.collect import main

    assert main(["--out", str(tmp_path / "c"), "--disk-budget-gb", "-1"]) == 2
    assert "positive" in capsys.readouterr().err
    assert main(["--out", str(tmp_path / "c"), "--workers", "0"]) == 2
    full = tmp_path / "full"
    full.mkdir()
    (full / "blob.bin").write_bytes(b"\0" * 2_000_000)  # already over a 1 MB budget: nothing is started
    assert (
        main(
            [
                "--out",
                str(full),
                "--families",
                "dense",
                "--town-seeds",
                "0",
                "--episodes-per-family",
                "1",
                "--disk-budget-gb",
                "0.001",
                "--width",
                "64",
                "--height",
                "32",
            ]
        )
        == 0
    )
    assert not [p for p in full.iterdir() if p.is_dir()]


def test_stats_without_check_does_not_count_a_bag_whose_data_is_gone(tmp_path, capsys):
    import shutil
    from pathlib import Path

    from sdv_bench.data.stats import main

    root = Path(__file__).resolve().parent.parent / "bags" / "sample"
    bags = sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))
    for b in bags:
        shutil.copytree(b, tmp_path / b.name, ignore=shutil.ignore_patterns(".cache"))
    cut = next((tmp_path / bags[0].name).glob("*.mcap"))
    cut.write_bytes(cut.read_bytes()[:100_000])  # truncated: its footer is gone
    assert main([str(tmp_path), "--json", str(tmp_path / "s.json")]) == 0
    out = capsys.readouterr().out
    assert "not counted, 1 unreadable bag" in out and bags[0].name in out
    report = json.loads((tmp_path / "s.json").read_text())
    assert sum(v["episodes"] for k, v in report.items() if k != "problems") == len(bags) - 1


def _run_node_in_child(mode: str) -> subprocess.CompletedProcess:
    code = f"""
import rclpy
from rclpy.node import Node
from sdv_base.node_main import run_node

class N(Node):
    def __init__(self):
        super().__init__("cut_off")
        self.create_timer(0.01, self.tick)

    def tick(self):
        if {mode!r} == "shutdown":
            rclpy.shutdown()              # what Ctrl-C does, then the callback's publish fails
        if {mode!r} == "late":
            # rclpy's SIGINT handler: KeyboardInterrupt in this thread at once, the context
            # shut down from its own thread a moment later (CI: inside take_message)
            import threading, time
            threading.Thread(target=lambda: (time.sleep(0.2), rclpy.shutdown())).start()
        raise RuntimeError("publisher's context is invalid")

run_node(N, "cut_off")
print("returned")
"""
    env = dict(os.environ, ROS_DOMAIN_ID="0", ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, env=env)


def test_a_callback_cut_off_by_shutdown_leaves_no_traceback():
    """sdv-graph's Ctrl-C once left a traceback from a node whose callback was publishing
    when the context went away; a real error outside a shutdown still raises."""
    r = _run_node_in_child("shutdown")
    assert r.returncode == 0 and "Traceback" not in r.stderr and "returned" in r.stdout, r.stderr
    r = _run_node_in_child("late")
    assert r.returncode == 0 and "Traceback" not in r.stderr and "returned" in r.stdout, r.stderr
    r = _run_node_in_child("error")
    assert r.returncode != 0 and "RuntimeError: publisher's context is invalid" in r.stderr


def test_a_flood_after_another_refusal_does_not_kill_the_encoder(ros_context):
    """Found by the flood bench in authenticated mode: a refusal, then a refusal for the
    rate, logged from one call site with two throttles, raised inside rclpy's logger."""
    import time

    from sdv_language.encoder_node import InstructionEncoderNode

    ctx, _ = ros_context
    node = InstructionEncoderNode(context=ctx)
    try:
        cdr = lambda b: b"\x00\x01\x00\x00" + (len(b) + 1).to_bytes(4, "little") + b + b"\x00"  # noqa: E731
        node._on_text(cdr(b"fly to the moon"))  # refused, not throttled
        for _ in range(30):
            node._on_text(cdr(b"turn left at the next junction"))  # 10 taken (9 as repeats), then "too many" (throttled)
        time.sleep(1.05)
        node._on_text(cdr(b"x" * 5000))  # refused again, not throttled
        # the same message again at once is answered again, not put in force again (sdv-say's re-send)
        assert node.accepted == 1 and node.dropped == 21 and node.refused == node.dropped + 2
    finally:
        node.destroy_node()


@pytest.mark.parametrize(
    "node, name, bad, good",
    [
        ("sdv_bench.viewer.viewer_node:ViewerNode", "jpeg_quality", 500, 50),
        ("sdv_bench.viewer.viewer_node:ViewerNode", "port", 70000, 0),
        ("sdv_language.encoder_node:InstructionEncoderNode", "max_bytes", 0, 200),
        ("sdv_control.policy.runtime.policy_node:PolicyNode", "input_timeout_s", -1.0, 0.5),
        ("sdv_bench.benchmark_node:BenchmarkNode", "status_every", 0, 5),
    ],
)
def test_numeric_parameters_carry_ranges_ros_enforces(ros_context, node, name, bad, good):
    import importlib

    from rclpy.exceptions import InvalidParameterValueException

    ctx, _ = ros_context
    mod, cls = node.split(":")
    Node = getattr(importlib.import_module(mod), cls)
    base = [P("port", value=0)] if name != "port" and cls == "ViewerNode" else []
    with pytest.raises(InvalidParameterValueException, match="out of range"):
        Node(context=ctx, parameter_overrides=base + [P(name, value=bad)])
    n = Node(context=ctx, parameter_overrides=base + ([P("port", value=0)] if name == "port" else []))
    try:
        r = n.set_parameters([P(name, value=bad)])[0]
        assert not r.successful and "out of range" in r.reason
        assert n.set_parameters([P(name, value=good)])[0].successful
    finally:
        n.destroy_node()


def test_an_out_of_range_parameter_at_start_is_one_line():
    from conftest import reserved_domain

    env = dict(os.environ, ROS_DOMAIN_ID=str(reserved_domain(8)), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    r = subprocess.run(
        [sys.executable, "-m", "sdv_language.encoder_node", "--ros-args", "-p", "max_bytes:=0"],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )
    out = [ln for ln in (r.stdout + r.stderr).strip().splitlines() if "[INFO]" not in ln]
    assert r.returncode == 2 and len(out) == 1 and "max_bytes out of range" in out[0], out


@pytest.mark.parametrize(
    "node",
    [
        "sdv_control.policy.runtime.policy_node:PolicyNode",
        "sdv_perception.segmenter_node:SegmenterNode",
        "sdv_language.encoder_node:InstructionEncoderNode",
    ],
)
def test_a_checkpoint_is_read_at_start_and_cannot_be_changed_later(ros_context, node):
    """Setting `checkpoint` on a running node used to be taken and silently do nothing."""
    import importlib

    ctx, _ = ros_context
    mod, cls = node.split(":")
    n = getattr(importlib.import_module(mod), cls)(context=ctx)
    try:
        r = n.set_parameters([P("checkpoint", value="/tmp/other.pt")])[0]
        assert not r.successful and "read-only" in r.reason.lower().replace(" ", "-")
    finally:
        n.destroy_node()


@pytest.mark.parametrize("cli", ["sdv-town-map", "sdv-demo"])
def test_an_output_folder_that_cannot_be_made_is_one_line(cli, tmp_path):
    """Found by fuzzing the CLIs: `--out ""` and a 300-character `--out` were tracebacks."""
    exe = os.path.join(os.path.dirname(sys.executable), cli)
    if not os.path.exists(exe):
        pytest.skip("package not pip-installed in this environment")
    from conftest import reserved_domain

    # a domain of its own: sdv-demo's default (42) is one of ros_context's, and a demo that
    # drove before failing left 'take the second left' latched in another test's graph
    env = dict(os.environ, ROS_DOMAIN_ID=str(reserved_domain(5)), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    for out in ("", "x" * 300):
        r = subprocess.run([exe, "--out", out], capture_output=True, text=True, timeout=120, cwd=tmp_path, env=env)
        err = [ln for ln in r.stderr.strip().splitlines() if ln.startswith(cli)]
        assert r.returncode == 2 and "Traceback" not in r.stderr and err, r.stderr[-500:]


def test_an_exception_in_a_finaliser_at_shutdown_is_one_line_not_a_traceback():
    """`sdv-graph`'s Ctrl-C test once found an "Exception ignored in" traceback from rclpy's
    Future.__del__ in a node's output (under load, not reproduced in 12 idle runs); from
    shutdown on, run_node reports such an exception in one line."""
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from sdv_base.node_main import _one_line_unraisable\n"
        "sys.unraisablehook = _one_line_unraisable('expert')\n"
        "class Future:\n"
        "    def __del__(self):\n"
        "        raise KeyboardInterrupt\n"
        "f = Future()\n"
        "del f\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0
    assert "Traceback" not in p.stderr
    assert "expert: ignored while shutting down, in Future.__del__: KeyboardInterrupt" in p.stderr
