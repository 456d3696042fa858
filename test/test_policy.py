"""ModelV2: shapes and heads, checkpoints and their refusals, the runner's input checks,
the training CLI end to end on the sample bags, and the policy node in town_sim's
lockstep over real rclpy."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import torch

from sdv_control.policy.network import checkpoint as ckpt
from sdv_control.policy.network.model import COMMAND_CLASSES, ModelV2, PolicyConfig
from sdv_control.policy.runtime.runner import PolicyRunner

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SAMPLE = os.path.join(ROOT, "bags", "sample")
TINY = dict(layers=(1, 1), widths=(8, 16), stem_width=8, vision_dim=32)


def tiny_checkpoint(path, encoder_identity="enc-test", **kw) -> str:
    torch.manual_seed(0)
    model = ModelV2(PolicyConfig(**{**TINY, **kw}))
    ckpt.save(str(path), model, encoder_identity, {"training": {"command": "test"}})
    return str(path)


def shipped_encoder_identity() -> str:
    from sdv_language.classifier import DEFAULT_CHECKPOINT
    from sdv_language.encoder import identity, load

    enc, vocab, _ = load(DEFAULT_CHECKPOINT)
    return identity(enc, vocab)


@pytest.mark.parametrize("preset", ["resnet10s", "resnet50"])
def test_every_head_has_its_shape(preset):
    model = ModelV2(PolicyConfig.preset(preset)).eval()
    out = model(torch.zeros(3, 4, 88, 200), torch.tensor([0.0, 5.0, 12.0]), torch.zeros(3, 128))
    assert out["steer"].shape == out["throttle"].shape == out["brake"].shape == out["speed"].shape == (3,)
    assert out["command_logits"].shape == (3, len(COMMAND_CLASSES))
    assert out["light_present_logit"].shape == out["limit_present_logit"].shape == (3,)
    assert out["light_state_logits"].shape == out["limit_value_logits"].shape == (3, 3)
    assert bool((out["steer"].abs() <= 1).all() and (out["throttle"] >= 0).all() and (out["brake"] <= 1).all())
    assert model.vision.fc.out_features == (1000 if preset == "resnet50" else 512)


def test_nonconditional_model_needs_no_instruction_and_language_model_does():
    free = ModelV2(PolicyConfig(conditioning="none", **TINY)).eval()
    assert free(torch.zeros(1, 4, 88, 200), torch.zeros(1), None)["steer"].shape == (1,)
    lang = ModelV2(PolicyConfig(**TINY)).eval()
    with pytest.raises(ValueError, match="embedding"):
        lang(torch.zeros(1, 4, 88, 200), torch.zeros(1), None)


def test_the_instruction_changes_the_command_head():
    """The NLP block reaches the command head: two embeddings give two outputs."""
    model = ModelV2(PolicyConfig(**TINY)).eval()
    x = torch.randn(1, 4, 88, 200)
    a = model(x, torch.zeros(1), torch.ones(1, 128))["command_logits"]
    b = model(x, torch.zeros(1), -torch.ones(1, 128))["command_logits"]
    assert not torch.allclose(a, b)


def test_checkpoint_round_trip_and_refusals(tmp_path):
    path = tiny_checkpoint(tmp_path / "p.pt")
    model, info = ckpt.load(path)
    assert info["encoder_identity"] == "enc-test" and model.cfg.widths == (8, 16)
    # another kind of checkpoint: named
    from sdv_perception.segmenter_node import DEFAULT_CHECKPOINT as SEG

    with pytest.raises(ckpt.PolicyCheckpointError, match="not an sdv policy checkpoint"):
        ckpt.load(SEG)
    # another class table
    with pytest.raises(ckpt.PolicyCheckpointError, match="segmentation classes"):
        ckpt.load(path, class_names=("a", "b"))
    # weights of another shape
    ck = torch.load(path, weights_only=True)
    ck["config"]["widths"] = [8, 32]
    torch.save(ck, tmp_path / "bad.pt")
    with pytest.raises(ckpt.PolicyCheckpointError, match="weights do not fit"):
        ckpt.load(str(tmp_path / "bad.pt"))
    # garbage and missing files
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ckpt.PolicyCheckpointError, match="cannot read"):
        ckpt.load(str(tmp_path / "junk.pt"))
    with pytest.raises(ckpt.PolicyCheckpointError, match="does not exist"):
        ckpt.load(str(tmp_path / "none.pt"))


def test_a_checkpoint_that_would_run_code_is_refused(tmp_path):
    class Payload:
        def __reduce__(self):
            return (os.system, (f"touch {tmp_path / 'pwned'}",))

    torch.save({"format": ckpt.FORMAT, "x": Payload()}, tmp_path / "evil.pt")
    with pytest.raises(ckpt.PolicyCheckpointError):
        ckpt.load(str(tmp_path / "evil.pt"))
    assert not (tmp_path / "pwned").exists()


def test_runner_brakes_with_a_reason_on_bad_input(tmp_path):
    r = PolicyRunner(tiny_checkpoint(tmp_path / "p.pt"))
    rgb, seg, emb = np.zeros((88, 200, 3), np.uint8), np.zeros((88, 200), np.uint8), np.zeros(128, np.float32)
    assert r.act(rgb, seg, 3.0, emb, "enc-test").ok
    cases = {
        "this policy takes 200x88": (np.zeros((176, 400, 3), np.uint8), seg, 3.0, emb, "enc-test"),
        "uint8": (rgb.astype(np.float32), seg, 3.0, emb, "enc-test"),
        "segmentation": (rgb, np.zeros((10, 10), np.uint8), 3.0, emb, "enc-test"),
        "NaN": (rgb, seg, float("nan"), emb, "enc-test"),
        "not a number": (rgb, seg, "fast", emb, "enc-test"),
        "no instruction": (rgb, seg, 3.0, None, "enc-test"),
        "length 64": (rgb, seg, 3.0, np.zeros(64, np.float32), "enc-test"),
        "trained with encoder enc-test": (rgb, seg, 3.0, emb, "other-encoder"),
        "infinite": (rgb, seg, 3.0, np.full(128, np.inf, np.float32), "enc-test"),
    }
    for why, args in cases.items():
        out = r.act(*args)
        assert not out.ok and why in out.reason and out.control == (0.0, 0.0, 1.0), (why, out.reason)


def test_training_cli_runs_resumes_and_refuses(tmp_path):
    from sdv_control.policy.training.policy import main

    out = tmp_path / "run"
    base = [
        "--data",
        SAMPLE,
        "--val-data",
        "",
        "--seen-val-data",
        "",
        "--out",
        str(out),
        "--batch",
        "8",
        "--samples",
        "48",
        "--eval-every",
        "24",
        "--threads",
        "1",
        "--preset",
        "resnet10s",
    ]
    assert main(base) == 0
    st = ckpt.read(str(out / "last.pt"))
    assert st["extra"]["step"] == 6 and len(st["extra"]["history"]) == 2
    assert st["encoder_identity"] == shipped_encoder_identity()
    val = st["extra"]["history"][-1]
    assert val["samples"] == 48 and np.isfinite(val["score"])
    best, info = ckpt.load(str(out / "best.pt"))
    assert info["extra"]["training"]["command"].startswith("sdv-train-policy")
    # resume: nothing left to do, the state is kept
    assert main(base + ["--resume"]) == 0
    assert ckpt.read(str(out / "last.pt"))["extra"]["step"] == 6
    # a different budget is refused rather than silently mixed
    assert main([*base[:-2], "--preset", "resnet10s", "--samples", "96", "--resume"]) == 2
    # no usable data
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["--data", str(empty), "--val-data", "", "--seen-val-data", "", "--out", str(tmp_path / "r2")]) == 2
    assert main(["--data", str(tmp_path / "nowhere"), "--out", str(tmp_path / "r3")]) == 2


def test_training_with_a_stopped_run_resumes_where_it_was(tmp_path):
    from sdv_control.policy.training.policy import main

    out = tmp_path / "run"
    base = [
        "--data",
        SAMPLE,
        "--val-data",
        "",
        "--seen-val-data",
        "",
        "--out",
        str(out),
        "--batch",
        "8",
        "--samples",
        "64",
        "--eval-every",
        "16",
        "--threads",
        "1",
        "--nlp",
        "finetune",
    ]
    assert main(base + ["--max-minutes", "0.0001"]) == 0  # stops at the first step
    first = ckpt.read(str(out / "last.pt"))["extra"]["step"]
    assert 0 < first < 8
    assert main(base + ["--resume"]) == 0
    st = ckpt.read(str(out / "last.pt"))
    assert st["extra"]["step"] == 8
    # the fine-tuned encoder ships beside the policy and the policy names it
    from sdv_language.encoder import identity, load

    enc, vocab, _ = load(str(out / "instruction_encoder.pt"))
    assert ckpt.read(str(out / "best.pt"))["encoder_identity"] == identity(enc, vocab)
    assert st["encoder_identity"] != shipped_encoder_identity()


@pytest.mark.parametrize("conditioning", ["language", "memory"])
def test_policy_node_drives_town_sim_in_lockstep(ros_context, tmp_path, conditioning):
    from conftest import spin_until
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter as P
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sdv_interfaces.msg import InstructionEmbedding, PolicyPrediction, VehicleControl
    from std_msgs.msg import String

    from sdv_control.policy.runtime.policy_node import PolicyNode
    from sdv_control.policy.runtime.prediction_msg import prediction_dict
    from sdv_language.encoder_node import InstructionEncoderNode
    from sdv_perception.segmenter_node import SegmenterNode
    from sdv_sim import ros_io
    from sdv_sim.sim_node import TownSimNode

    ctx, _ = ros_context
    path = tiny_checkpoint(tmp_path / "p.pt", encoder_identity=shipped_encoder_identity(), conditioning=conditioning)
    sim = TownSimNode(
        context=ctx,
        parameter_overrides=[
            P("town_family", value="dense"),
            P("town_seed", value=1100),
            P("episode_seed", value=2),
            P("npc_count", value=0),
            P("camera_width", value=200),
            P("camera_height", value=88),
            P("lockstep_timeout_s", value=5.0),
        ],
    )
    seg = SegmenterNode(context=ctx)
    enc = InstructionEncoderNode(context=ctx)
    pol = PolicyNode(context=ctx, parameter_overrides=[P("checkpoint", value=path)])
    probe = Node("probe", context=ctx)
    controls, preds = [], []
    probe.create_subscription(
        VehicleControl, "vehicle/control", controls.append, QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    )
    probe.create_subscription(
        PolicyPrediction, "policy/prediction", preds.append, QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    )
    latched = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    say = probe.create_publisher(String, "instruction/text", latched)
    nodes = (sim, seg, enc, pol, probe)
    ex = SingleThreadedExecutor(context=ctx)
    for n in nodes:
        ex.add_node(n)
    try:
        # No instruction yet: frames are answered, with the brake held.
        assert spin_until(ex, lambda: len(controls) >= 3, timeout=30.0)
        assert all(ros_io.parse_control(c) == (0.0, 0.0, 1.0) for c in controls)
        assert "no instruction yet: holding the brake" in pol._said
        say.publish(String(data="turn left at the next intersection"))
        n0 = sim.obs.frame
        assert spin_until(ex, lambda: sim.obs.frame >= n0 + 25, timeout=60.0), sim.obs.frame
        assert sim.obs.counters.lockstep_timeouts == 0
        assert pol.counts["answered"] >= 20 and pol.counts["missing_inputs"] == 0
        stamps = [(c.header.stamp.sec, c.header.stamp.nanosec) for c in controls]
        assert len(set(stamps)) == len(stamps)  # one answer per frame
        last = preds[-1]
        assert last.command in COMMAND_CLASSES and set(last.command_names) == set(COMMAND_CLASSES)
        keys = prediction_dict(last)
        assert {"light_state", "limit_kmh", "speed", "p_LEFT"} <= keys.keys()
        assert isinstance(keys["speed"], float) and isinstance(keys["p_LEFT"], float)  # numbers, not strings
        if conditioning == "memory":  # where it is in the instruction, from the odometry's yaw
            assert last.has_progress
            assert {"junctions_passed", "turns_made", "step", "in_junction", "manoeuvres"} <= keys.keys()
        # An embedding from another encoder: refused (logged once), the car brakes, the node keeps serving.
        bad = InstructionEmbedding(encoder="someone-else", embedding=[0.0] * 128)
        fake = probe.create_publisher(
            InstructionEmbedding,
            "instruction/embedding",
            QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL),
        )
        fake.publish(bad)
        assert spin_until(ex, lambda: pol.embedding_identity == "someone-else", timeout=10.0)
        n1 = pol.counts["refused"]
        assert spin_until(ex, lambda: pol.counts["refused"] >= n1 + 3, timeout=30.0)
        assert ros_io.parse_control(controls[-1]) == (0.0, 0.0, 1.0)
        assert any("embedding from encoder someone-else" in s for s in pol._said)
    finally:
        ex.shutdown()
        for n in nodes:
            n.destroy_node()


def test_policy_node_brakes_on_a_frame_without_segmentation(ros_context, tmp_path):
    """No segmenter in the graph: each frame is answered with the brake after the timeout and counted."""
    from conftest import spin_until
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter as P

    from sdv_control.policy.runtime.policy_node import PolicyNode
    from sdv_sim.sim_node import TownSimNode

    ctx, _ = ros_context
    sim = TownSimNode(
        context=ctx,
        parameter_overrides=[P("camera_width", value=200), P("camera_height", value=88), P("lockstep_timeout_s", value=5.0)],
    )
    pol = PolicyNode(
        context=ctx,
        parameter_overrides=[P("checkpoint", value=tiny_checkpoint(tmp_path / "p.pt")), P("input_timeout_s", value=0.2)],
    )
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(sim)
    ex.add_node(pol)
    try:
        assert spin_until(ex, lambda: pol.counts["missing_inputs"] >= 3, timeout=30.0)
        assert sim.obs.counters.lockstep_timeouts == 0 and pol.last.reason.startswith("missing seg")
        assert sim.obs.speed == 0.0
    finally:
        ex.shutdown()
        sim.destroy_node()
        pol.destroy_node()


def test_a_frame_left_behind_by_a_newer_one_is_dropped_not_braked_for(ros_context, tmp_path):
    """The frame of a reset that another reset followed at once (the benchmark's) never
    gets its segmentation: it was braked for after the timeout with a "no seg" warning at
    every episode. Once a newer frame is answered, the older one is dropped and counted."""
    import time

    from conftest import spin_until
    from nav_msgs.msg import Odometry
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter as P
    from sdv_interfaces.msg import VehicleControl
    from sensor_msgs.msg import Image

    from sdv_base.ros_graph import RELIABLE
    from sdv_control.policy.runtime.policy_node import CAMERA_QOS, SEG_QOS, PolicyNode
    from sdv_sim import ros_io

    ctx, _ = ros_context
    pol = PolicyNode(
        context=ctx,
        parameter_overrides=[P("checkpoint", value=tiny_checkpoint(tmp_path / "p.pt")), P("input_timeout_s", value=0.3)],
    )
    probe = Node("probe", context=ctx)
    pub_rgb = probe.create_publisher(Image, "camera/rgb/image_raw", CAMERA_QOS)
    pub_seg = probe.create_publisher(Image, "perception/segmentation", SEG_QOS)
    pub_odom = probe.create_publisher(Odometry, "vehicle/odometry", RELIABLE)
    stamps = []
    probe.create_subscription(
        VehicleControl, "vehicle/control", lambda m: stamps.append(ros_io.stamp_ns(m.header.stamp)), RELIABLE
    )
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(pol)
    ex.add_node(probe)

    def frame(t: float, with_seg: bool) -> None:
        stamp = ros_io.stamp_of(t)
        pub_rgb.publish(ros_io.image_msg(np.zeros((88, 200, 3), np.uint8), "rgb8", stamp))
        if with_seg:
            pub_seg.publish(ros_io.image_msg(np.zeros((88, 200), np.uint8), "mono8", stamp))
        odom = Odometry()
        odom.header.stamp = stamp
        odom.pose.pose.orientation.w = 1.0
        pub_odom.publish(odom)

    try:
        deadline = time.monotonic() + 10.0
        topics = ("camera/rgb/image_raw", "perception/segmentation", "vehicle/odometry")
        while time.monotonic() < deadline and not all(pol.count_publishers(t) for t in topics):
            ex.spin_once(timeout_sec=0.05)
        frame(1.0, with_seg=False)  # its segmentation never comes
        frame(11.0, with_seg=True)
        assert spin_until(ex, lambda: ros_io.stamp_ns(ros_io.stamp_of(11.0)) in stamps, timeout=10.0)
        end = time.monotonic() + 1.0  # past the input timeout
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
        assert stamps == [ros_io.stamp_ns(ros_io.stamp_of(11.0))]
        assert pol.counts["superseded"] == 1 and pol.counts["missing_inputs"] == 0
    finally:
        ex.shutdown()
        pol.destroy_node()
        probe.destroy_node()


def test_policy_node_refuses_a_wrong_checkpoint_in_one_line(tmp_path):
    import subprocess
    import sys

    from conftest import reserved_domain

    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"junk")
    env = dict(os.environ, ROS_DOMAIN_ID=str(reserved_domain(15)))
    exe = os.path.join(os.path.dirname(sys.executable), "policy")
    p = subprocess.run([exe, "--ros-args", "-p", f"checkpoint:={bad}"], env=env, capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    lines = [ln for ln in p.stdout.splitlines() if ln.strip()]
    assert len(lines) == 1 and "cannot read policy checkpoint" in lines[0], p.stdout + p.stderr
    assert "Traceback" not in p.stderr
    json.dumps(lines)  # printable


def test_target_speed_pedals_pull_away_and_stop():
    from sdv_control.policy.runtime.runner import pedals_for

    thr, br = pedals_for(8.0, 0.0, 1.0)
    assert thr > 0.5 and br == 0.0  # standing still, told to go: go
    thr, br = pedals_for(0.0, 8.0, 1.0)
    assert thr == 0.0 and br > 0.5  # moving, told to stop: brake
    assert pedals_for(0.1, 0.1, 1.0) == (0.0, 0.6)  # standing, told to stand: hold
    thr, _ = pedals_for(8.0, 8.0, 1.0)
    assert 0.0 < thr < 0.1  # cruising: just the resistance


def test_runner_modes_and_export(tmp_path):
    path = tiny_checkpoint(tmp_path / "p.pt")
    rgb, seg, emb = np.zeros((88, 200, 3), np.uint8), np.zeros((88, 200), np.uint8), np.zeros(128, np.float32)
    for mode in ("target_speed", "direct"):
        out = PolicyRunner(path, longitudinal=mode).act(rgb, seg, 3.0, emb, "enc-test")
        assert out.ok and 0 <= out.throttle <= 1 and 0 <= out.brake <= 1 and out.target_speed >= 0
    with pytest.raises(ValueError, match="longitudinal"):
        PolicyRunner(path, longitudinal="cruise")
    ckpt.export(path, str(tmp_path / "shipped.pt"))
    m, info = ckpt.load(str(tmp_path / "shipped.pt"))
    assert info["encoder_identity"] == "enc-test" and info["extra"]["exported_from"] == "p.pt"


def test_the_shipped_policy_loads_and_matches_the_shipped_encoder():
    """What the demo drives with: it loads with weights only, is under 25 MB, and names
    the encoder the encoder node serves by default."""
    assert os.path.getsize(ckpt.DEFAULT_CHECKPOINT) < 25e6
    model, info = ckpt.load(ckpt.DEFAULT_CHECKPOINT)
    assert info["encoder_identity"] == shipped_encoder_identity()
    memory, minfo = ckpt.load(ckpt.shipped_checkpoint("memory"), agent="memory")  # the demo's default
    assert minfo["encoder_identity"] == shipped_encoder_identity()
    assert (memory.cfg.width, memory.cfg.height) == (200, 88)
    assert (model.cfg.width, model.cfg.height) == (200, 88)
    assert info["extra"]["training"]["command"].startswith("sdv-train-policy")


def test_a_re_offered_frame_is_answered_again_with_the_same_control(ros_context, tmp_path):
    """An answer published before town_sim had matched the policy's publisher is lost, and
    town_sim re-offers the frame; ignoring re-offers of an answered frame held both nodes on
    frame 0 for good (a fresh clone's four default nodes, CI). The re-offer gets the same
    control again, computed once."""
    import time

    from conftest import spin_until
    from nav_msgs.msg import Odometry
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter as P
    from sdv_interfaces.msg import VehicleControl
    from sensor_msgs.msg import Image

    from sdv_base.ros_graph import RELIABLE
    from sdv_control.policy.runtime.policy_node import CAMERA_QOS, SEG_QOS, PolicyNode
    from sdv_sim import ros_io

    ctx, _ = ros_context
    pol = PolicyNode(context=ctx, parameter_overrides=[P("checkpoint", value=tiny_checkpoint(tmp_path / "p.pt"))])
    probe = Node("probe", context=ctx)
    pub_rgb = probe.create_publisher(Image, "camera/rgb/image_raw", CAMERA_QOS)
    pub_seg = probe.create_publisher(Image, "perception/segmentation", SEG_QOS)
    pub_odom = probe.create_publisher(Odometry, "vehicle/odometry", RELIABLE)
    got: list[tuple[int, tuple[float, ...]]] = []
    probe.create_subscription(
        VehicleControl,
        "vehicle/control",
        lambda m: got.append((ros_io.stamp_ns(m.header.stamp), ros_io.parse_control(m))),
        RELIABLE,
    )
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(pol)
    ex.add_node(probe)
    stamp = ros_io.stamp_of(3.0)

    def offer() -> None:
        pub_rgb.publish(ros_io.image_msg(np.zeros((88, 200, 3), np.uint8), "rgb8", stamp))
        pub_seg.publish(ros_io.image_msg(np.zeros((88, 200), np.uint8), "mono8", stamp))
        odom = Odometry()
        odom.header.stamp = stamp
        odom.pose.pose.orientation.w = 1.0
        pub_odom.publish(odom)

    try:
        deadline = time.monotonic() + 10.0
        topics = ("camera/rgb/image_raw", "perception/segmentation", "vehicle/odometry")
        while time.monotonic() < deadline and not all(pol.count_publishers(t) for t in topics):
            ex.spin_once(timeout_sec=0.05)
        while time.monotonic() < deadline and not pol.count_subscribers("vehicle/control"):
            ex.spin_once(timeout_sec=0.05)
        offer()
        assert spin_until(ex, lambda: len(got) == 1, timeout=10.0)
        offer()  # the same frame again: town_sim did not get the answer
        assert spin_until(ex, lambda: len(got) == 2, timeout=10.0)
        assert got[0] == got[1] and got[0][0] == ros_io.stamp_ns(stamp)
        assert pol.counts["re_answered"] == 1
        assert pol.counts["answered"] + pol.counts["refused"] + pol.counts["missing_inputs"] <= 1  # computed once
    finally:
        ex.shutdown()
        pol.destroy_node()
        probe.destroy_node()
