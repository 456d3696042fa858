"""The red-light rule (light_rule.py): a red read by the lamp reader stops the car short
of the stop line and holds it there until green; a yellow is stopped for only where the
car can stop; a red first seen too late, a glimpse or no light asks for nothing; and the
runner brakes with it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sdv_control.policy.rules.combine import BRAKE_TO_STOP_FROM, obey
from sdv_control.policy.rules.evidence import Verdict
from sdv_control.policy.rules.red_light import (
    DECEL,
    GO_FRAMES,
    LOST_FRAMES,
    STAND_BEFORE_LINE_M,
    RedLightRule,
)
from sdv_control.policy.runtime.runner import pedals_for

RED = {"red": 0.97, "yellow": 0.02, "green": 0.01}
YELLOW = {"red": 0.02, "yellow": 0.97, "green": 0.01}
GREEN = {"red": 0.01, "yellow": 0.02, "green": 0.97}


def drive(rule: RedLightRule, line_at: float, state_at, v0: float = 7.0, frames: int = 400, see=lambda d: -1.0 < d < 25.0):
    """A car on a straight road towards a stop line `line_at` m ahead, following the
    rule's cap (else v0) at most 4 m/s^2 either way, or braking as the runner does once the
    rule's needed deceleration comes near its plan; the lamp reader reads the light while
    `see(distance)`, with the state `state_at(frame)` and the true distance."""
    x, v, xs, vs = 0.0, v0, [], []
    for k in range(frames):
        d = line_at - x
        cap = rule.update(0.97 if see(d) else 0.02, state_at(k), d, v)
        need = rule.decel_needed(v)
        if need >= BRAKE_TO_STOP_FROM * DECEL and v > 0.3:
            v = max(0.0, v - min(need, 7.0) * 0.1)
        elif min(v0, cap) < 0.3 and v < 0.3:
            v = 0.0
        else:
            v = max(0.0, min(v + 0.4, max(min(v0, cap), v - 0.4)))
        x += v * 0.1
        xs.append(x)
        vs.append(v)
    return np.asarray(xs), np.asarray(vs)


def test_a_red_stops_the_car_short_of_the_line_and_green_lets_it_go():
    rule = RedLightRule()
    xs, vs = drive(rule, line_at=40.0, state_at=lambda k: RED if k < 150 else GREEN)
    stood = np.nonzero(vs < 0.05)[0]
    assert len(stood) > 50  # stood at the red, not crept through it
    where = 40.0 - xs[stood[0]]
    assert 0.0 < where and abs(where - STAND_BEFORE_LINE_M) < 0.5
    assert xs[149] < 40.0  # still before the line when the light turns
    assert xs[-1] > 60.0 and vs[-1] > 6.0  # and on at green, at speed
    assert rule.stops == 1 and not rule.armed


def test_the_red_holds_the_car_as_long_as_it_lasts():
    rule = RedLightRule()
    xs, vs = drive(rule, line_at=30.0, state_at=lambda k: RED, frames=600)
    assert xs[-1] < 30.0 and vs[-1] == 0.0 and rule.armed


def test_green_releases_a_standing_car_to_the_network():
    rule = RedLightRule()
    for _ in range(4):
        rule.update(0.97, RED, 8.0, 3.0)
    for _ in range(20):
        rule.update(0.97, RED, STAND_BEFORE_LINE_M, 0.0)
    for _ in range(GO_FRAMES):
        cap = rule.update(0.97, GREEN, STAND_BEFORE_LINE_M, 0.0)
    assert math.isinf(cap) and not rule.armed and not rule.going and rule.stops == 1


def test_the_reader_erring_long_does_not_push_the_line_away():
    """The reader read 16.7 m for 12.3 at 8 m/s and the car stood past the line: the
    shortest read arms the rule, later reads only bring the line nearer."""
    rule = RedLightRule()
    for d in (16.7, 12.3, 14.0):
        rule.update(0.97, RED, d, 8.0)
    assert rule.armed and rule.distance_m == pytest.approx(12.3 - 0.8)  # brought forward one frame
    rule.update(0.97, RED, 15.0, 8.0)
    assert rule.distance_m == pytest.approx(12.3 - 1.6)  # the odometry's 0.8 m a frame, never the longer read


def test_a_yellow_is_stopped_for_only_where_the_car_can_stop():
    rule = RedLightRule()
    xs, vs = drive(rule, line_at=40.0, state_at=lambda k: YELLOW if k < 120 else GREEN)
    assert vs.min() < 0.05  # far enough: stopped
    rule = RedLightRule()
    for _ in range(5):
        cap = rule.update(0.97, YELLOW, 3.0, 10.0)  # 3 m before the line at 10 m/s
    assert math.isinf(cap) and not rule.armed


def test_a_red_first_seen_too_late_is_driven_through_not_stopped_in():
    rule = RedLightRule()
    for _ in range(5):
        cap = rule.update(0.97, RED, 2.5, 8.0)
    assert math.isinf(cap) and not rule.armed


def test_no_light_a_green_or_a_glimpse_asks_for_nothing():
    for see, state in ((lambda d: False, RED), (lambda d: True, GREEN), (lambda d: 12.0 < d < 12.3, RED)):
        rule = RedLightRule()
        xs, vs = drive(rule, line_at=40.0, state_at=lambda k, state=state: state, see=see, frames=120)
        assert vs.min() == pytest.approx(7.0) and not rule.armed


def test_a_light_lost_from_view_releases_the_stop():
    rule = RedLightRule()
    for _ in range(4):
        rule.update(0.97, RED, 15.0, 5.0)
    assert rule.armed
    for _ in range(LOST_FRAMES):
        rule.update(0.02, RED, 0.0, 5.0)
    assert not rule.armed and not rule.going


def test_the_runner_stops_at_a_red_its_lamp_reads(tmp_path):
    """The runner's own path: a lamp policy with supervised decisions, its lamp reading
    red 10 m ahead at 6 m/s, brakes to a stop short of the line; with the rule off there
    is no rule to say so."""
    import torch
    from test_memory import TINY

    from sdv_control.policy.network import checkpoint as ckpt
    from sdv_control.policy.network.model import ModelV2, PolicyConfig
    from sdv_control.policy.runtime.runner import PolicyRunner

    path = tmp_path / "m.pt"
    torch.manual_seed(0)
    ckpt.save(str(path), ModelV2(PolicyConfig(**TINY, conditioning="memory", lamp=True)), "enc-test", {})
    rgb, seg = np.zeros((88, 200, 3), np.uint8), np.zeros((88, 200), np.uint8)
    emb = np.ones(128, np.float32)
    outs = {}
    for on in (True, False):
        r = PolicyRunner(str(path), agent="memory", decision="supervised", rules="red_light" if on else "none")
        assert ("red_light" in r.rules) == on

        def red_lamp(image, _orig=r.model.lamp.forward):
            out = _orig(image)
            return {
                "present_logit": torch.full_like(out["present_logit"], 6.0),
                "state_logits": torch.tensor([[6.0, 0.0, 0.0]]).expand_as(out["state_logits"]),
                "distance": torch.full_like(out["distance"], 10.0 / 25.0),
            }

        r.model.lamp.forward = red_lamp
        for _ in range(4):
            out = r.act(rgb, seg, 6.0, emb, "enc-test", yaw=0.0, instruction_key=1, instruction_text="turn left")
        outs[on] = out
    # 6 m/s with about 6 m of room needs 3 m/s^2, above 80% of the plan: the runner brakes with it
    assert outs[True].brake > 0.1 and outs[True].throttle == 0.0 and outs[True].target_speed == 0.0
    assert outs[True].red_light_m is not None and 7.0 < outs[True].red_light_m < 10.0
    assert outs[False].red_light_m is None  # off: the network alone (its target here is its own)


def test_a_rule_braking_to_its_line_never_brakes_less_than_the_network(tmp_path):
    """The network braking hard for something ahead of the line keeps its brake when a
    rule starts braking to the line itself (the rule's deceleration is gentler)."""

    from test_memory import TINY

    from sdv_control.policy.network import checkpoint as ckpt
    from sdv_control.policy.network.model import ModelV2, PolicyConfig
    from sdv_control.policy.runtime.runner import PolicyRunner

    path = tmp_path / "m.pt"
    ckpt.save(str(path), ModelV2(PolicyConfig(**TINY, conditioning="memory", lamp=True)), "enc-test", {})
    r = PolicyRunner(str(path), agent="memory", decision="supervised", rules="red_light")
    horizon = r.model.cfg.target_horizon * 0.1
    # armed, its line as far ahead as 5 m/s stops in at 2.2 m/s^2 (88% of its plan): it brakes to it
    rule = RedLightRule(armed=True, distance_m=STAND_BEFORE_LINE_M + 25.0 / (2 * 2.2))
    verdict = Verdict("red_light", 0.0, rule.decel_needed(5.0), distance_m=rule.distance_m)
    got = obey([verdict], 0.0, 0.0, 1.0, 5.0, horizon, pedals_for)
    assert (got.target, got.throttle, got.brake) == (0.0, 0.0, 1.0)  # the network's full brake stands
    assert got.governing == "red_light"
    got = obey([verdict], 0.0, 0.0, 0.0, 5.0, horizon, pedals_for)
    assert 0.0 < got.brake < 1.0  # alone, the rule's own deceleration
