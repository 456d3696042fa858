"""The policy's run-time configuration: one default everywhere, and a rule that cannot act
refused in one line rather than silently not run."""

from __future__ import annotations

import pytest

from sdv_control.policy.runtime.config import (
    DEFAULT_DECISION,
    DEFAULT_RULES,
    RunnerConfig,
    parse_rules,
    rules_text,
)


def test_the_rules_parameter_reads_default_none_and_names():
    assert parse_rules("default") is None
    assert parse_rules("none") == () and parse_rules("") == ()
    assert parse_rules("stop_sign, vehicle_ahead") == ("stop_sign", "vehicle_ahead")
    with pytest.raises(ValueError, match="unknown rule 'pedestrian'"):
        parse_rules("stop_sign pedestrian")


def test_each_mode_gets_the_rules_it_can_run_by_default():
    assert RunnerConfig().decision == DEFAULT_DECISION
    assert RunnerConfig().rules_for(memory=True, lamp=True) == DEFAULT_RULES
    assert "red_light" not in RunnerConfig().rules_for(memory=True, lamp=False)  # no lamp reader to read
    assert "stop_sign" not in RunnerConfig(stop_checkpoint="").rules_for(memory=True, lamp=True)
    for mode in ("network", "counted"):
        assert RunnerConfig(decision=mode).rules_for(memory=True, lamp=True) == ()
    assert RunnerConfig().rules_for(memory=False, lamp=False) == ()  # ModelV2 without memory has no supervisor


def test_a_rule_that_cannot_act_is_refused_in_one_line():
    for mode in ("network", "counted"):
        with pytest.raises(ValueError, match=f"cannot act under decision {mode}") as e:
            RunnerConfig.build(decision=mode, rules="vehicle_ahead")
        assert "\n" not in str(e.value)
    with pytest.raises(ValueError, match="lamp reader"):
        RunnerConfig(rules=("red_light",)).rules_for(memory=True, lamp=False)
    with pytest.raises(ValueError, match="memory policy"):
        RunnerConfig(rules=("lane_guard",)).rules_for(memory=False, lamp=False)
    with pytest.raises(ValueError, match="stop_checkpoint is empty"):
        RunnerConfig(rules=("stop_sign",), stop_checkpoint="")
    with pytest.raises(ValueError, match="unknown decision mode"):
        RunnerConfig(decision="guess")


def test_the_benchmark_switches_become_the_rules_parameter():
    assert rules_text("landmarks") == "default"
    assert rules_text("landmarks", vehicle_ahead=True) == "stop_sign,red_light,lane_guard,vehicle_ahead"
    assert rules_text("landmarks", lane_guard=False) == "stop_sign,red_light"
    assert rules_text("network", lane_guard=False) == "default"  # nothing to drop where no rule runs
    with pytest.raises(ValueError):
        RunnerConfig.build(decision="network", rules=rules_text("network", vehicle_ahead=True))


def test_the_policy_node_refuses_a_rule_its_mode_cannot_run_in_one_line(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    from conftest import reserved_domain

    BIN = Path(sys.executable).parent
    import os

    env = dict(os.environ, ROS_DOMAIN_ID=str(reserved_domain(13)), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    p = subprocess.run(
        [str(BIN / "policy"), "--ros-args", "-p", "decision:=network", "-p", "rules:=vehicle_ahead"],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 2, p.stdout + p.stderr
    lines = [ln for ln in (p.stdout + p.stderr).splitlines() if ln.strip()]
    assert len(lines) == 1 and "cannot act under decision network" in lines[0], lines


def test_a_profile_times_every_stage_and_changes_no_output(tmp_path):
    """sdv-policy-bench --profile: the runner's stages timed, the outputs the same as
    without the profile (it only reads the clock)."""
    import numpy as np
    import torch
    from test_memory import TINY

    from sdv_control.policy.network import checkpoint as ckpt
    from sdv_control.policy.network.model import ModelV2, PolicyConfig
    from sdv_control.policy.runtime.profile import StageProfile
    from sdv_control.policy.runtime.runner import PolicyRunner

    path = tmp_path / "m.pt"
    torch.manual_seed(0)
    ckpt.save(str(path), ModelV2(PolicyConfig(**TINY, conditioning="memory")), "enc-test", {})
    rgb, seg = np.zeros((88, 200, 3), np.uint8), np.zeros((88, 200), np.uint8)
    emb = np.ones(128, np.float32)
    outs = []
    for profiled in (False, True):
        r = PolicyRunner(str(path), agent="memory", decision="supervised", rules="lane_guard")
        r.profile = StageProfile() if profiled else None
        outs.append(
            [r.act(rgb, seg, 3.0, emb, "enc-test", yaw=0.0, instruction_key=1, instruction_text="turn left") for _ in range(3)]
        )
        if profiled:
            stages = r.profile.summary(3)
            assert {"checks", "network", "branch", "rule lane_guard", "tracker", "output"} <= set(stages)
            assert all(s["share_of_frames"] == 1.0 for s in stages.values())
    assert [o.control for o in outs[0]] == [o.control for o in outs[1]]
