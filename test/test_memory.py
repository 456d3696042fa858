"""The memory policy (issue 13): its progress state from routes and from its own heads,
the network taking it, the training script on the sample bags, and the runner keeping
and resetting the state across frames and instructions."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
import torch

from sdv_control.policy.network import checkpoint as ckpt
from sdv_control.policy.network.inputs import PROGRESS_DIM
from sdv_control.policy.network.model import COMMAND_CLASSES, ModelV2, PolicyConfig
from sdv_control.policy.rules.progress import JunctionPassed, ProgressTracker, manoeuvre_of, progress_features
from sdv_control.policy.runtime.runner import PolicyRunner
from sdv_control.policy.training.progress_labels import route_progress

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SAMPLE = os.path.join(ROOT, "bags", "sample")
TINY = dict(layers=(1, 1), widths=(8, 16), stem_width=8, vision_dim=32)


def test_progress_features_count_junctions_turns_and_sides_since_the_last_turn():
    assert progress_features([]).tolist() == [1, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 1, 0, 0]
    s_lr = JunctionPassed("STRAIGHT", True, True)
    s_r = JunctionPassed("STRAIGHT", False, True)
    left = JunctionPassed("LEFT", True, False)
    f = progress_features([s_lr, s_r])
    assert f.shape == (PROGRESS_DIM,) and f.dtype == np.float32
    # no turn yet; 2 junctions; 2 since the start; 1 offered a left, 2 a right
    assert f.tolist() == [1, 0, 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 1, 0, 0, 0, 1]
    # after a turn, the counts since it start again (a two-step instruction's second step)
    f = progress_features([s_lr, left, s_r])
    assert f.tolist() == [0, 1, 0, 0, 0, 0, 1, 0, 1, 0, 0, 1, 0, 0, 0, 1, 0]
    # counts saturate instead of overflowing
    assert progress_features([s_lr] * 9)[3:7].tolist() == [0, 0, 0, 1]


def test_manoeuvre_is_read_from_the_yaw_turned():
    assert manoeuvre_of(math.pi / 2) == "LEFT" and manoeuvre_of(-math.pi / 2) == "RIGHT"
    assert manoeuvre_of(0.2) == "STRAIGHT"


def test_tracker_counts_a_junction_once_with_hysteresis_and_resets():
    t = ProgressTracker()
    yaw = 0.0
    seq = [0.1] * 5 + [0.9] + [0.1] + [0.9] * 10 + [0.2, 0.8] + [0.1] * 6
    for k, p in enumerate(seq):
        if 7 <= k < 17:
            yaw += math.pi / 2 / 10  # a left turn while inside
        t.update(p, 0.9, 0.2, yaw)
    # a one-frame blip is no junction, a one-frame dip inside does not end it
    assert t.summary() == {
        "junctions_passed": 1,
        "turns_made": 1,
        "step": 2,
        "in_junction": False,
        "manoeuvres": ["LEFT"],
        "bends": 0,
    }
    assert t.passed == [JunctionPassed("LEFT", True, False)]
    t.reset()
    assert t.summary()["junctions_passed"] == 0 and t.features().tolist() == progress_features([]).tolist()


def test_tracker_does_not_count_a_bend_the_command_head_did_not_call_a_junction():
    """A bend's paved corner fires the in-junction head like a junction; the command head
    said LANE_FOLLOW on its approach, so it is a bend, and a real junction after it is
    still the first one (stage 6 stopped 16-28 m before it, blocked)."""
    t = ProgressTracker()
    yaw = 0.0

    def passage(command_p: float) -> None:
        nonlocal yaw
        for k, p in enumerate([0.05] * 20 + [0.95] * 12 + [0.05] * 5):
            if 20 <= k < 30:
                yaw += math.pi / 2 / 10
            t.update(p, 0.95, 0.9, yaw, junction_command_p=command_p if k < 20 else 0.1)

    passage(0.1)  # a left bend: LANE_FOLLOW up to it
    assert t.passed == [] and t.bends == 1 and not t.inside
    assert t.in_bend  # just out of it: the runner drives LANE_FOLLOW, the supervisor waits
    passage(0.97)  # the junction of the instruction: a junction command on the approach
    assert [j.manoeuvre for j in t.passed] == ["LEFT"] and t.summary()["bends"] == 1 and not t.in_bend
    t.reset()
    assert t.bends == 0


def test_a_bend_is_driven_with_the_branch_of_the_way_it_bends():
    """Driven with LANE_FOLLOW, stage 6 ended a bend's turn about 20 degrees early beside
    a building's apron and left the road; while the car turns through a bend the tracker
    names the turn branch of its direction (from the yaw turned since the last steady
    heading), and nothing once the car is square with the new road or at a junction."""
    for sign, branch in ((1.0, "LEFT"), (-1.0, "RIGHT")):
        t = ProgressTracker()
        yaw, seen = 0.0, []
        for k, p in enumerate([0.05] * 20 + [0.95] * 12 + [0.05] * 15):
            if 20 <= k < 30:
                yaw += sign * math.pi / 2 / 10
            t.update(p, 0.95, 0.9, yaw, junction_command_p=0.1)
            seen.append(t.bend_branch)
        assert seen[:20] == [None] * 20  # the straight road before it
        assert seen[23:28] == [branch] * 5  # inside, 36 to 72 degrees turned
        assert seen[29:] == [None] * len(seen[29:])  # square with the new road: LANE_FOLLOW again
    t = ProgressTracker()  # a bend the in-junction head never fired on: the car's turn alone
    yaw, seen = 0.0, []
    for k in range(40):
        if 20 <= k < 30:
            yaw -= math.pi / 2 / 10
        t.update(0.05, 0.5, 0.5, yaw, junction_command_p=0.1)
        seen.append(t.bend_branch)
    assert seen[:20] == [None] * 20 and seen[22:28] == ["RIGHT"] * 6 and seen[30:] == [None] * 10
    t = ProgressTracker()  # a junction the command head called one: the plan decides, not the bend
    yaw = 0.0
    for k, p in enumerate([0.05] * 20 + [0.95] * 12):
        if 20 <= k < 30:
            yaw += math.pi / 2 / 10
        t.update(p, 0.95, 0.9, yaw, junction_command_p=0.98)
        assert t.bend_branch is None
    t.forget_heading()
    assert t._steady_yaw is None


def test_route_progress_labels_the_sample_episodes():
    from sdv_data.dataset import BagDataset

    ds = BagDataset(SAMPLE)
    for ep in ds.episodes:
        rp = route_progress(ep.meta, ep.arrays["x"], ep.arrays["y"])
        n = ep.n
        assert rp.features.shape == (n, PROGRESS_DIM) and rp.in_junction.shape == (n,)
        # every junction of the route is entered and then counted as passed, in order
        junctions = len(ep.meta["route"]["junction_commands"])
        entered = int(np.sum(np.diff(np.concatenate([[0], rp.in_junction])) > 0))
        assert entered == junctions
        passed = rp.features[:, 3:7].argmax(1)
        assert passed[0] == 0 and passed[-1] == min(junctions, 3) and np.all(np.diff(passed) >= 0)
        # the expert's command is a junction command on the junction frames (up to the
        # last metre or two: it reads the next 2 m waypoint)
        cmd = np.asarray(ep.arrays["command"]).astype(int)
        assert np.mean(np.isin(cmd[rp.in_junction > 0], [1, 2, 3, 6])) > 0.75
        assert np.all(rp.offers_left[rp.in_junction > 0] >= 0)


def test_memory_network_takes_progress_and_picks_its_branch_itself():
    torch.manual_seed(0)
    m = ModelV2(PolicyConfig(**TINY, conditioning="memory")).eval().requires_grad_(False)
    x, v = torch.rand(2, 4, 88, 200), torch.zeros(2)
    emb = torch.randn(2, 128)
    p0 = torch.from_numpy(np.stack([progress_features([]), progress_features([JunctionPassed("STRAIGHT", 1, 1)])]))
    out = m(x, v, (emb, p0, None))
    for k in ("junction_logit", "offers_left_logit", "offers_right_logit"):
        assert out[k].shape == (2,)
    assert out["command_logits"].shape == (2, len(COMMAND_CLASSES))
    # the progress is an input of the command head
    out2 = m(x, v, (emb, p0.flip(0), None))
    assert not torch.allclose(out["command_logits"], out2["command_logits"])
    # teacher forcing: the branch given is the branch driven
    steers = {
        round(float(m(x[:1], v[:1], (emb[:1], p0[:1], torch.tensor([c])))["steer"][0]), 6) for c in range(len(COMMAND_CLASSES))
    }
    assert len(steers) == len(COMMAND_CLASSES)
    own = int(out["command_logits"][0].argmax())
    forced = m(x[:1], v[:1], (emb[:1], p0[:1], torch.tensor([own])))
    assert torch.allclose(forced["steer"], out["steer"][:1])


def test_memory_trains_with_the_training_script_from_a_cil_checkpoint(tmp_path, capsys):
    from sdv_control.policy.training.policy import main

    cil = tmp_path / "cil.pt"
    torch.manual_seed(0)
    ckpt.save(str(cil), ModelV2(PolicyConfig.preset("resnet10s", conditioning="command")), None, {})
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
                "memory",
                "--init",
                str(cil),
            ]
        )
        == 0
    )
    assert "new: command, junction, nlp, progress" in capsys.readouterr().out
    st = ckpt.read(str(out / "last.pt"))
    assert st["config"]["conditioning"] == "memory" and st["encoder_identity"]
    val = st["extra"]["history"][-1]["val"]
    assert all(0.0 <= r["junction_acc"] <= 1.0 for r in val.values())
    model, _ = ckpt.load(str(out / "best.pt"), agent="memory")
    assert model.cfg.conditioning == "memory"


def test_memory_runner_needs_yaw_and_resets_on_a_new_instruction(tmp_path):
    path = tmp_path / "m.pt"
    torch.manual_seed(0)
    ckpt.save(str(path), ModelV2(PolicyConfig(**TINY, conditioning="memory")), "enc-test", {})
    r = PolicyRunner(str(path), agent="memory")
    rgb, seg = np.zeros((88, 200, 3), np.uint8), np.zeros((88, 200), np.uint8)
    emb = np.ones(128, np.float32)
    out = r.act(rgb, seg, 2.0, emb, "enc-test")
    assert not out.ok and "yaw" in out.reason
    out = r.act(rgb, seg, 2.0, emb, "enc-test", yaw=0.0, instruction_key=1)
    assert not out.ok and "text" in out.reason  # counted decisions read the instruction's plan
    text = "turn left at the next junction"
    out = r.act(rgb, seg, 2.0, emb, "enc-test", yaw=0.0, instruction_key=1, instruction_text=text)
    assert out.ok and out.progress["junctions_passed"] == 0 and out.progress["step"] == 1
    r.tracker.passed.append(JunctionPassed("LEFT", True, True))
    assert (
        r.act(rgb, seg, 2.0, emb, "enc-test", yaw=0.0, instruction_key=1, instruction_text=text).progress["junctions_passed"] == 1
    )
    assert (
        r.act(rgb, seg, 2.0, emb, "enc-test", yaw=0.0, instruction_key=2, instruction_text=text).progress["junctions_passed"] == 0
    )
    assert (
        PolicyRunner(str(path), agent="memory", decision="network")
        .act(rgb, seg, 2.0, emb, "enc-test", yaw=0.0, instruction_key=1)
        .ok
    )  # the command head alone: no text needed
    with pytest.raises(ckpt.PolicyCheckpointError, match="is a memory checkpoint, not modelv2"):
        PolicyRunner(str(path), agent="modelv2")


def test_counted_decision_takes_the_branch_its_count_says(tmp_path):
    """decision=counted: near the junction the count names, the branch driven is the
    plan's direction whatever the command head prefers; before it, STRAIGHT."""
    path = tmp_path / "m.pt"
    torch.manual_seed(0)
    ckpt.save(str(path), ModelV2(PolicyConfig(**TINY, conditioning="memory")), "enc-test", {})
    r = PolicyRunner(str(path), agent="memory", decision="counted")
    rgb, seg = np.zeros((88, 200, 3), np.uint8), np.zeros((88, 200), np.uint8)
    emb = np.ones(128, np.float32)
    r.tracker.inside = True  # the network's junction head says: in a junction
    for _ in range(5):
        r.tracker._sides.append((0.1, 0.9))  # offering a right
    text = "take the second right"
    out = r.act(rgb, seg, 2.0, emb, "enc-test", yaw=0.0, instruction_key=1, instruction_text=text)
    assert out.command == "STRAIGHT" and out.command_probs["STRAIGHT"] == 1.0  # the first right: drive on
    r.tracker.reset()
    r.tracker.passed.append(JunctionPassed("STRAIGHT", False, True))
    r.tracker.inside = True
    r.tracker._evidence = [1.0]  # the command head called it a junction on the approach
    for _ in range(5):
        r.tracker._sides.append((0.1, 0.9))
    r._latched = None
    out = r.act(rgb, seg, 2.0, emb, "enc-test", yaw=0.0, instruction_key=1, instruction_text=text)
    assert out.command == "RIGHT"
    r.tracker._evidence = [0.1]  # LANE_FOLLOW on the approach: a bend, whatever the count says
    r._latched = None
    out = r.act(rgb, seg, 2.0, emb, "enc-test", yaw=0.0, instruction_key=1, instruction_text=text)
    assert out.command == "LANE_FOLLOW"
    # turning through that bend, 40 degrees to the right of the heading held before it:
    # the right branch, the way the road bends, not the plan's turn
    r.tracker._steady_yaw, r.tracker._last_yaw = 0.0, math.radians(-40.0)
    out = r.act(rgb, seg, 2.0, emb, "enc-test", yaw=math.radians(-40.0), instruction_key=1, instruction_text=text)
    assert out.command == "RIGHT"


def test_the_goal_is_not_stopped_at_while_the_count_says_it_is_ahead(tmp_path):
    """The command head's STOP (the route's goal) 26 m before the third junction of "drive
    straight at the third intersection" left a car standing; the count overrules it until
    the plan is done."""
    from sdv_control.policy.network.model import COMMAND_CLASSES
    from sdv_language.plan import instruction_plan

    path = tmp_path / "m.pt"
    ckpt.save(str(path), ModelV2(PolicyConfig(**TINY, conditioning="memory")), "enc-test", {})
    r = PolicyRunner(str(path), agent="memory", decision="supervised")
    r._plan = instruction_plan("drive straight at the third intersection")
    r.tracker.passed = [JunctionPassed("STRAIGHT", True, True)] * 2
    stop = COMMAND_CLASSES.index("STOP")
    assert r._counted(stop) == "LANE_FOLLOW"
    r.tracker.passed.append(JunctionPassed("STRAIGHT", True, True))
    assert r._counted(stop) is None  # done: the goal may be here


@pytest.mark.parametrize("conditioning", ["language", "memory"])
def test_saliency_maps_of_modelv2_and_the_memory_policy(tmp_path, conditioning):
    from sdv_control.policy.network.saliency import main

    path = tmp_path / "p.pt"
    torch.manual_seed(0)
    ckpt.save(str(path), ModelV2(PolicyConfig(**TINY, conditioning=conditioning)), "enc-test", {})
    assert (
        main(["--checkpoint", str(path), "--bag", SAMPLE, "--frames", "2", "--heads", "command", "--out", str(tmp_path / "s")])
        == 0
    )
    assert (tmp_path / "s" / "saliency_command.png").stat().st_size > 0


def test_every_shipped_policy_checkpoint_loads_as_its_agent():
    from sdv_control.policy.runtime.runner import make_runner

    for agent in ("modelv2", "memory", "noconditional", "gcil", "cil", "modelv1"):
        path = ckpt.shipped_checkpoint(agent)
        assert os.path.getsize(path) < 25e6, path  # the 25 MB limit
        r = make_runner(path, threads=1, agent=agent)
        assert r.agent == agent
    r = make_runner(ckpt.shipped_checkpoint("memory"), threads=1)
    rgb, seg = np.zeros((88, 200, 3), np.uint8), np.zeros((88, 200), np.uint8)
    out = r.act(
        rgb,
        seg,
        0.0,
        np.zeros(128, np.float32),
        r.encoder_identity,
        yaw=0.0,
        instruction_key=1,
        instruction_text="take the second right",
    )
    assert out.ok and out.progress["junctions_passed"] == 0


def test_shipped_memory_policy_tracks_a_two_step_episode_driven_by_the_expert():
    """In the closed loop (TownEnv, a test town), the expert drives a two-decision episode
    while the shipped memory policy watches every frame (camera, ground-truth
    segmentation, speed, yaw): its own junction heads must count the route's junctions
    and read each manoeuvre the expert made."""
    from sdv_bench.closed_loop import EpisodeCase, run_episode
    from sdv_control.agents import ExpertAgent, PolicyAgent
    from sdv_control.episodes import sample_episode
    from sdv_control.policy.runtime.config import RunnerConfig
    from sdv_sim import CameraConfig, SimConfig, TownEnv
    from sdv_sim.town_generator import generate_town

    watcher = PolicyAgent(RunnerConfig(ckpt.shipped_checkpoint("memory"), threads=1), seg="gt")
    expert = ExpertAgent()
    seen = []

    class Both:
        name = "expert+memory"

        def reset(self, env, spec, route, instruction):
            expert.reset(env, spec, route, instruction)
            watcher.reset(env, spec, route, instruction)

        def act(self, obs):
            watcher.act(obs)
            seen.append(watcher.last.progress)
            return expert.act(obs)

    case = EpisodeCase("dense", 1101, 900_001, "clear_noon", 0, decisions=2)
    env = TownEnv(SimConfig(camera=CameraConfig(width=200, height=88)))
    try:
        r = run_episode(env, case, Both(), max_frames=1200)
    finally:
        env.close()
    assert r is not None and r["end_reason"] == "success", r["end_reason"]
    _, route = sample_episode(generate_town("dense", 1101), 900_001, n_decisions=2)
    want = [j.command.name for j in route.junctions]
    assert seen[0]["junctions_passed"] == 0 and seen[0]["step"] == 1
    assert seen[-1]["manoeuvres"] == want  # every junction, the way it was driven
    if any(m != "STRAIGHT" for m in want):
        assert seen[-1]["step"] == 2 and seen[-1]["turns_made"] == sum(m != "STRAIGHT" for m in want)


@pytest.mark.parametrize("conditioning", ["language", "memory", "none"])
def test_policy_bench_times_the_unguided_policies(tmp_path, conditioning):
    import json as _json

    from sdv_control.policy.runtime.inference_bench import main

    path = tmp_path / "p.pt"
    torch.manual_seed(0)
    ckpt.save(str(path), ModelV2(PolicyConfig(**TINY, conditioning=conditioning)), "enc-test", {})
    assert (
        main(
            [
                "--checkpoint",
                str(path),
                "--bag",
                SAMPLE,
                "--frames",
                "5",
                "--train-steps",
                "1",
                "--batch",
                "4",
                "--json",
                str(tmp_path / "b.json"),
            ]
        )
        == 0
    )
    res = _json.loads((tmp_path / "b.json").read_text())
    assert res["infer_ms_mean"] > 0 and res["train_samples_per_s_2_threads"] > 0


@pytest.mark.parametrize("shared, lamp", [(True, True), (False, False)])
def test_every_branch_from_one_pass_equals_a_pass_per_branch(shared, lamp):
    """The runner drives a branch other than the command head's from the first pass's
    `branch_*` outputs: the same numbers a second pass with that branch gives."""
    torch.manual_seed(0)
    m = ModelV2(PolicyConfig(**TINY, conditioning="memory", shared_target_speed=shared, lamp=lamp)).eval()
    x = torch.rand(2, 4, 88, 200)
    sp = torch.tensor([1.0, 6.0])
    emb, feats = torch.randn(2, 128), torch.rand(2, 17)
    with torch.no_grad():
        every = m(x, sp, (emb, feats, None), all_branches=True)
        for k in range(5):
            one = m(x, sp, (emb, feats, torch.tensor([k, k])))
            for name in ("steer", "throttle", "brake", "target_speed"):
                assert torch.allclose(every[f"branch_{name}"][:, k], one[name], atol=1e-5), (name, k)
        assert "branch_steer" not in m(x, sp, (emb, feats, None))


def test_a_turn_once_begun_is_finished_with_its_branch(tmp_path):
    """At a junction's threshold the branch's sources take turns (the landmark verdict's
    STRAIGHT, the bend rule's turn, the command head's LANE_FOLLOW) and a car 40 degrees
    into its left turn was sent straight on into a sign: the turn branch driven last is
    kept while the car is still turning that way, and released once it is round."""
    from sdv_control.policy.network import checkpoint as ckpt
    from sdv_control.policy.runtime.runner import PolicyRunner

    torch.manual_seed(0)
    path = tmp_path / "m.pt"
    ckpt.save(str(path), ModelV2(PolicyConfig(**TINY, conditioning="memory")), "enc-test", {})
    r = PolicyRunner(str(path), agent="memory", decision="supervised", stop_checkpoint="")
    t, yaw = r.tracker, 0.0
    for _ in range(12):  # a steady heading, the command head sure a junction is near
        t.update(0.05, 0.5, 0.5, yaw, junction_command_p=0.9)
    r._driven = "LEFT"
    lane, straight = COMMAND_CLASSES.index("LANE_FOLLOW"), COMMAND_CLASSES.index("STRAIGHT")
    assert r._counted(lane) is None  # not turning yet: the command head's lane
    yaw += math.radians(2)
    t.update(0.05, 0.5, 0.5, yaw, junction_command_p=0.9)
    assert r._counted(lane) is None  # 2 degrees: a lane's wobble
    yaw += math.radians(6)
    t.update(0.05, 0.5, 0.5, yaw, junction_command_p=0.9)
    assert r._counted(lane) == "LEFT"  # 6-8 degrees: begun (a verdict taken back there sent wrong t1186 askew)
    for _ in range(3):
        yaw += math.radians(10)
        t.update(0.05, 0.5, 0.5, yaw, junction_command_p=0.9)
    assert r._counted(lane) == "LEFT" and r._counted(straight) == "LEFT"  # 30 degrees into it
    r._driven = "RIGHT"
    assert r._counted(lane) is None  # a right branch while the car turns left is not held
    r._driven = "LEFT"
    for _ in range(6):
        yaw += math.radians(10)
        t.update(0.05, 0.5, 0.5, yaw, junction_command_p=0.9)
    assert r._counted(lane) is None  # 90 degrees: round, the lane again
