"""The baselines (noconditional, gcil, cil): each trains a few steps on the sample bags
with the one training script, each drives lockstep frames through the policy node (the
privileged ones on the route advisor's guidance), and a checkpoint of one agent is
refused by another agent's loader in one line."""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch

from sdv_control.policy.network import checkpoint as ckpt
from sdv_control.policy.network import checkpoint_cli
from sdv_control.policy.network.inputs import goal_features, goal_in_car_frame
from sdv_control.policy.network.model import AGENT_OF, COMMAND_CLASSES, ModelV2, PolicyConfig
from sdv_control.policy.runtime.runner import PolicyRunner

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SAMPLE = os.path.join(ROOT, "bags", "sample")
TINY = dict(layers=(1, 1), widths=(8, 16), stem_width=8, vision_dim=32)


def tiny(path, conditioning: str) -> str:
    torch.manual_seed(0)
    ckpt.save(str(path), ModelV2(PolicyConfig(**TINY, conditioning=conditioning)), None, {})
    return str(path)


def test_goal_features_put_the_goal_in_the_car_frame():
    f, left = goal_in_car_frame(10.0, 20.0, 10.0, 0.0, np.pi / 2)  # facing +y, goal 20 m ahead
    assert abs(f - 20.0) < 1e-9 and abs(left) < 1e-9
    f, left = goal_in_car_frame(0.0, 0.0, 10.0, 0.0, np.pi / 2)  # 10 m to the left
    assert abs(f) < 1e-9 and abs(left - 10.0) < 1e-9
    g = goal_features(np.array([25.0, 1000.0]), np.array([-50.0, 0.0]))
    assert g.shape == (2, 3) and g[0].tolist() == pytest.approx([0.5, -1.0, np.hypot(25, 50) / 100])
    assert g[1].tolist() == [3.0, 0.0, 3.0]  # far goals are clipped, not lost


def test_cil_branches_follow_the_command():
    torch.manual_seed(0)
    m = ModelV2(PolicyConfig(**TINY, conditioning="command")).eval()
    x, v = torch.zeros(len(COMMAND_CLASSES), 4, 88, 200), torch.zeros(len(COMMAND_CLASSES))
    out = m(x, v, torch.arange(len(COMMAND_CLASSES)))
    # the same frame under each command goes through its own branch
    assert len(set(round(s, 6) for s in out["steer"].tolist())) == len(COMMAND_CLASSES)
    with pytest.raises(ValueError, match="conditioned on command: the route planner"):
        m(x, v, None)


@pytest.mark.parametrize("conditioning", ["none", "goal", "command"])
def test_each_baseline_trains_with_the_training_script(tmp_path, conditioning):
    from sdv_control.policy.training.policy import main

    out = tmp_path / "run"
    assert (
        main(
            [
                "--data",
                SAMPLE,
                "--val-data",
                SAMPLE,
                "--seen-val-data",
                "",
                "--out",
                str(out),
                "--batch",
                "8",
                "--samples",
                "32",
                "--eval-every",
                "16",
                "--threads",
                "1",
                "--conditioning",
                conditioning,
            ]
        )
        == 0
    )
    st = ckpt.read(str(out / "last.pt"))
    assert st["config"]["conditioning"] == conditioning
    assert st["extra"]["training"]["agent"] == AGENT_OF[conditioning]
    assert st["encoder_identity"] is None  # no instruction, no encoder
    assert all(np.isfinite(h["score"]) for h in st["extra"]["history"])
    model, _ = ckpt.load(str(out / "best.pt"), agent=AGENT_OF[conditioning])
    assert model.cfg.conditioning == conditioning


def test_a_checkpoint_of_one_agent_is_refused_by_another_agents_loader(tmp_path):
    cil = tiny(tmp_path / "cil.pt", "command")
    for agent in ("gcil", "noconditional", "modelv2"):
        with pytest.raises(ckpt.PolicyCheckpointError, match=r"cil\.pt is a cil checkpoint, not " + agent):
            PolicyRunner(cil, agent=agent)
    assert PolicyRunner(cil, agent="cil").agent == "cil"


def test_guided_runner_brakes_without_or_with_bad_guidance(tmp_path):
    rgb, seg = np.zeros((88, 200, 3), np.uint8), np.zeros((88, 200), np.uint8)
    cil = PolicyRunner(tiny(tmp_path / "c.pt", "command"))
    gcil = PolicyRunner(tiny(tmp_path / "g.pt", "goal"))
    assert cil.act(rgb, seg, 2.0, guidance={"command_id": "1"}).ok
    assert cil.act(rgb, seg, 2.0, guidance={"command_id": "9"}).ok  # unknown id: LANE_FOLLOW branch
    assert gcil.act(rgb, seg, 2.0, guidance={"goal_forward": "30", "goal_left": "-4"}).ok
    for r, g, why in (
        (cil, None, "no route guidance yet"),
        (gcil, None, "no route guidance yet"),
        (cil, {"command_id": "left"}, "unusable"),
        (gcil, {"goal_forward": "1"}, "unusable"),
        (gcil, {"goal_forward": "nan", "goal_left": "0"}, "NaN"),
    ):
        out = r.act(rgb, seg, 2.0, guidance=g)
        assert not out.ok and why in out.reason and out.control == (0.0, 0.0, 1.0)
    # the non-conditional baseline needs nothing but the camera and its speed
    assert PolicyRunner(tiny(tmp_path / "n.pt", "none")).act(rgb, seg, 2.0).ok


@pytest.mark.parametrize("conditioning", ["command", "goal"])
def test_guided_baseline_drives_lockstep_frames_on_the_route_advisor(ros_context, tmp_path, conditioning):
    from conftest import spin_until
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter as P
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sdv_interfaces.msg import VehicleControl

    from sdv_control.expert_node import ExpertNode
    from sdv_control.policy.runtime.policy_node import PolicyNode
    from sdv_perception.segmenter_node import SegmenterNode
    from sdv_sim.sim_node import TownSimNode

    ctx, _ = ros_context
    path = tiny(tmp_path / "b.pt", conditioning)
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
    advisor = ExpertNode(context=ctx, parameter_overrides=[P("drive", value=False)])
    pol = PolicyNode(context=ctx, parameter_overrides=[P("checkpoint", value=path), P("agent", value=AGENT_OF[conditioning])])
    probe = Node("probe", context=ctx)
    controls = []
    probe.create_subscription(
        VehicleControl, "vehicle/control", controls.append, QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    )
    nodes = (sim, SegmenterNode(context=ctx), advisor, pol, probe)
    ex = SingleThreadedExecutor(context=ctx)
    for n in nodes:
        ex.add_node(n)
    try:
        assert spin_until(ex, lambda: sim.obs.frame >= 15, timeout=60.0), sim.obs.frame
        assert sim.obs.counters.lockstep_timeouts == 0
        assert pol.counts["answered"] >= 10 and pol.counts["missing_inputs"] == 0 and pol.last.ok
        stamps = [(c.header.stamp.sec, c.header.stamp.nanosec) for c in controls]
        assert len(set(stamps)) == len(stamps)  # the advisor does not drive: one answer per frame
    finally:
        ex.shutdown()
        for n in nodes:
            n.destroy_node()


@pytest.fixture(scope="module")
def modelv1_checkpoint(tmp_path_factory):
    """A ModelV1 trained a few steps by the training script on the sample bags, on an NLP
    block pre-trained a few steps (the MiniLM weights come from the PyPI package)."""
    from sdv_control.policy.network.modelv1_text import main as pretrain
    from sdv_control.policy.training.policy import main

    d = tmp_path_factory.mktemp("v1")
    assert pretrain(["--steps", "3", "--batch", "8", "--threads", "1", "--out", str(d / "nlp.pt")]) == 0
    assert (
        main(
            [
                "--data",
                SAMPLE,
                "--val-data",
                "",
                "--seen-val-data",
                "",
                "--out",
                str(d / "run"),
                "--batch",
                "8",
                "--samples",
                "16",
                "--eval-every",
                "8",
                "--threads",
                "1",
                "--model",
                "modelv1",
                "--nlp-block",
                str(d / "nlp.pt"),
            ]
        )
        == 0
    )
    return str(d / "run" / "last.pt")


def test_minilm_separates_sentences_as_the_published_model_does():
    from sdv_language.minilm import load_pretrained

    m, tok = load_pretrained()
    with torch.no_grad():
        e = torch.nn.functional.normalize(
            m(*tok.batch(["A man is eating food.", "A man is eating a piece of bread.", "The girl is carrying a baby."])), dim=1
        )
    # sentence-transformers' own example pair scores 0.755 with all-MiniLM-L6-v2
    assert float(e[0] @ e[1]) == pytest.approx(0.755, abs=0.01)
    assert float(e[0] @ e[2]) < 0.1


def test_modelv1_trains_loads_and_refuses_other_agents(modelv1_checkpoint, tmp_path):
    from sdv_control.policy.network.modelv1 import load
    from sdv_control.policy.runtime.runner import ModelV1Runner, make_runner

    model, nlp, info = load(modelv1_checkpoint)
    assert info["extra"]["training"]["agent"] == "modelv1"
    assert os.path.getsize(modelv1_checkpoint) < 60e6
    r = make_runner(modelv1_checkpoint)
    assert isinstance(r, ModelV1Runner)
    rgb, seg, depth = np.zeros((88, 200, 3), np.uint8), np.zeros((88, 200), np.uint8), np.full((88, 200), np.inf, np.float32)
    assert r.act(rgb, seg, 2.0, depth, 1, 0.0).reason == "no instruction yet"
    assert r.set_instruction("   ") == "empty instruction"
    assert r.set_instruction("turn left at the next intersection") is None
    assert r.act(rgb, seg, 2.0, depth, 1, 0.0).ok and r.act(rgb, seg, 2.2, depth, 1, 0.1).ok
    assert "depth" in r.act(rgb, seg, 2.0, None, 1, 0.2).reason
    # each loader refuses the other's files in one line
    with pytest.raises(ckpt.PolicyCheckpointError, match="is a modelv1 checkpoint"):
        PolicyRunner(modelv1_checkpoint)
    with pytest.raises(ckpt.PolicyCheckpointError, match="is a modelv1 checkpoint, not cil"):
        make_runner(modelv1_checkpoint, agent="cil")
    with pytest.raises(ckpt.PolicyCheckpointError, match="is a gcil checkpoint, not modelv1"):
        load(tiny(tmp_path / "g.pt", "goal"))
    # exported for shipping: no optimiser state, still loads, validation table readable
    assert checkpoint_cli.main([modelv1_checkpoint, str(tmp_path / "v1.pt")]) == 0
    assert os.path.getsize(tmp_path / "v1.pt") < os.path.getsize(modelv1_checkpoint)
    assert load(str(tmp_path / "v1.pt"))[2]["extra"]["exported_from"] == "last.pt"
    assert checkpoint_cli.main(["--table", modelv1_checkpoint]) == 0


def test_modelv1_drives_lockstep_frames_through_the_policy_node(ros_context, modelv1_checkpoint):
    from conftest import spin_until
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter as P
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    from sdv_control.policy.runtime.policy_node import PolicyNode
    from sdv_perception.segmenter_node import SegmenterNode
    from sdv_sim.sim_node import TownSimNode

    ctx, _ = ros_context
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
    pol = PolicyNode(context=ctx, parameter_overrides=[P("checkpoint", value=modelv1_checkpoint), P("agent", value="modelv1")])
    probe = Node("probe", context=ctx)
    say = probe.create_publisher(
        String,
        "instruction/text",
        QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL),
    )
    nodes = (sim, SegmenterNode(context=ctx), pol, probe)
    ex = SingleThreadedExecutor(context=ctx)
    for n in nodes:
        ex.add_node(n)
    try:
        assert spin_until(ex, lambda: pol.last is not None, timeout=30.0)
        assert pol.last.reason == "no instruction yet"
        say.publish(String(data="turn right at the next junction"))
        n0 = sim.obs.frame
        assert spin_until(ex, lambda: sim.obs.frame >= n0 + 12, timeout=60.0)
        assert pol.counts["answered"] >= 8 and pol.counts["missing_inputs"] == 0 and pol.last.ok
        assert sim.obs.counters.lockstep_timeouts == 0
    finally:
        ex.shutdown()
        for n in nodes:
            n.destroy_node()


def test_sdv_benchmark_runs_a_privileged_baseline_with_its_route_advisor(tmp_path):
    import json

    from sdv_bench.benchmark import main

    path = tiny(tmp_path / "cil.pt", "command")
    out = tmp_path / "bench"
    assert (
        main(
            [
                "--agent",
                "cil",
                "--checkpoint",
                path,
                "--suite",
                "quick",
                "--episodes",
                "1",
                "--families",
                "dense",
                "--out",
                str(out),
                "--json",
                str(tmp_path / "r.json"),
                "--no-report",
            ]
        )
        == 0
    )
    res = json.loads((tmp_path / "r.json").read_text())
    ep = res["episodes"][0]
    assert "not_run" not in ep and ep["lockstep_timeouts"] == 0 and ep["frames"] > 0
    # a checkpoint of another agent is refused before anything starts
    assert main(["--agent", "gcil", "--checkpoint", path, "--suite", "quick", "--out", str(tmp_path / "b2")]) == 2


@pytest.mark.parametrize("agent", ["noconditional", "gcil", "cil", "modelv1"])
def test_every_shipped_baseline_loads_as_its_agent_and_fits_the_size_limit(agent):
    from sdv_control.policy.network.checkpoint import shipped_checkpoint
    from sdv_control.policy.runtime.runner import make_runner

    path = shipped_checkpoint(agent)
    if not os.path.exists(path):
        pytest.skip(f"{agent} not shipped")
    assert os.path.getsize(path) <= 25e6
    r = make_runner(path, agent=agent)
    assert r.agent == agent
    info = r.info["extra"]["training"]
    assert info["samples"] == 180000 and info["data"] == "bags/policy"  # the equal budget of the table


def test_modelv1_and_modelv2_drive_through_the_one_agent_interface(modelv1_checkpoint, tmp_path):
    """The closed loop's PolicyAgent runs any runner through Frame / act_on: ModelV1 (its
    own text encoder, depth and light state) and a ModelV2 baseline alike, on a real
    TownEnv observation; a rule asked of ModelV1 is refused, not ignored."""
    from sdv_control.agents import PolicyAgent
    from sdv_control.policy.runtime.config import RunnerConfig
    from sdv_sim import CameraConfig, SimConfig, TownEnv
    from sdv_sim.sim_env import EpisodeConfig

    env = TownEnv(SimConfig(camera=CameraConfig(width=200, height=88)))
    try:
        obs, _ = env.reset(options=EpisodeConfig("dense", 1000, 3, "clear_noon", 0))
        for path in (modelv1_checkpoint, tiny(tmp_path / "n.pt", "none")):
            agent = PolicyAgent(RunnerConfig(path, threads=1), seg="gt")
            agent.reset(env, None, None, "turn left at the next intersection")
            control, _ = agent.act(obs)
            assert agent.last.ok, agent.last.reason
            assert all(np.isfinite(control))
    finally:
        env.close()
    with pytest.raises(ValueError, match="needs a memory policy"):
        PolicyAgent(RunnerConfig(modelv1_checkpoint, rules=("lane_guard",)))
