"""The stop-sign reader and its rule: outputs, the stop a seen sign asks for (a full stop
short of the line, a wait, and going on without stopping again for the same sign),
checkpoint refusals, the labels are the simulator's own, and sdv-train-stop end to end
on the sample bags (with resume)."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
import torch

from sdv_control.policy.readers.lamp import LampReader
from sdv_control.policy.readers.lamp import save as save_lamp
from sdv_control.policy.readers.stop_sign import StopSignReader, load, save
from sdv_control.policy.rules.combine import BRAKE_TO_STOP_FROM
from sdv_control.policy.rules.stop_sign import (
    DECEL,
    GO_M,
    GO_SPEED,
    IGNORE_AFTER_M,
    LINE_BEFORE_SIGN_M,
    STAND_FRAMES,
    StopSignRule,
)
from sdv_sim.infractions import STOP_SPEED, STOP_ZONE_M

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SAMPLE = os.path.join(ROOT, "bags", "sample")


def test_reader_outputs_and_rows():
    torch.manual_seed(0)
    r = StopSignReader().eval()
    out = r(torch.rand(2, 4, 88, 200) - 0.5)
    assert set(out) == {"present_logit", "distance"} and out["present_logit"].shape == (2,)
    x = torch.rand(1, 4, 88, 200) - 0.5
    y = x.clone()
    y[:, :, r.cfg.rows :] = 0.3  # below the rows it reads: no change
    assert torch.equal(r(x)["present_logit"], r(y)["present_logit"])


def drive(rule: StopSignRule, sign_at: float, v0: float = 7.0, frames: int = 400, see=lambda d: 3.0 < d < 22.0):
    """A car on a straight road towards a sign `sign_at` m ahead, its speed following the
    rule's cap (and otherwise v0) at most 4 m/s^2 either way, or braking as the runner does
    once the rule's needed deceleration comes near its plan; the reader sees the sign
    while `see(distance)` and reads the true distance. Returns (positions, speeds)."""
    x, v, xs, vs = 0.0, v0, [], []
    for _ in range(frames):
        d = sign_at - x
        cap = rule.update(0.95 if see(d) else 0.02, d, v)
        need = rule.decel_needed(v)
        if need >= BRAKE_TO_STOP_FROM * DECEL and v > 0.3:  # the runner brakes to the spot
            v = max(0.0, v - min(need, 7.0) * 0.1)
        elif min(v0, cap) < 0.3 and v < 0.3:
            v = 0.0  # pedals_for holds the brake
        else:
            v = max(0.0, min(v + 0.4, max(min(v0, cap), v - 0.4)))
        x += v * 0.1
        xs.append(x)
        vs.append(v)
    return np.asarray(xs), np.asarray(vs)


def test_a_seen_sign_stops_the_car_short_of_the_line_then_lets_it_go():
    rule = StopSignRule()
    xs, vs = drive(rule, sign_at=40.0)
    stood = np.nonzero(vs < STOP_SPEED)[0]
    assert len(stood) >= STAND_FRAMES  # a full stop, held
    where = 40.0 - xs[stood[0]]
    assert 0.0 < where < STOP_ZONE_M and abs(where - LINE_BEFORE_SIGN_M) < 0.5  # short of the line, in the zone
    assert xs[-1] > 40.0 + IGNORE_AFTER_M and vs[-1] > 6.0  # and then on, at speed
    assert rule.stops == 1 and not rule.armed


def test_the_served_sign_glimpsed_again_does_not_stop_the_car_twice():
    rule = StopSignRule()
    # the reader sees the sign again from the line (within 3 m) after the stop
    xs, vs = drive(rule, sign_at=40.0, see=lambda d: -2.0 < d < 22.0)
    stood = vs < STOP_SPEED
    starts = np.nonzero(np.diff(stood.astype(int)) == 1)[0]
    assert len(starts) == 1 and rule.stops == 1


def test_after_the_stop_the_car_pulls_away():
    """Stood at the line with the sign in view, the policy's own target asked for nothing
    and the car stood for good: for GO_M after the stop the rule says `going`."""
    rule = StopSignRule()
    for _ in range(4):
        rule.update(0.95, LINE_BEFORE_SIGN_M + 0.01, 0.0)
    for _ in range(STAND_FRAMES):
        rule.update(0.95, LINE_BEFORE_SIGN_M, 0.0)
    assert rule.stops == 1 and rule.going
    for _ in range(int(GO_M / (GO_SPEED * 0.1)) + 1):
        rule.update(0.95, 1.0, GO_SPEED)
    assert not rule.going


def test_a_stop_far_from_the_sign_does_not_serve_it():
    rule = StopSignRule()
    for _ in range(4):
        rule.update(0.95, 18.0, 0.0)  # standing behind a car, the sign 18 m on
    for _ in range(3 * STAND_FRAMES):
        rule.update(0.95, 18.0, 0.0)
    assert rule.armed and rule.stops == 0


def test_no_sign_or_a_glimpse_asks_for_nothing():
    for see in (lambda d: False, lambda d: 10.0 < d < 10.3):  # never, or two frames
        rule = StopSignRule()
        xs, vs = drive(rule, sign_at=40.0, see=see, frames=120)
        assert vs.min() == pytest.approx(7.0) and not rule.armed


def test_a_sign_driven_past_is_given_up():
    rule = StopSignRule()
    rule.update(0.9, 6.0, 8.0)
    for _ in range(3):
        rule.update(0.9, 6.0, 8.0)
    assert rule.armed
    for _ in range(20):  # the car keeps 8 m/s whatever the cap (someone else drives)
        rule.update(0.0, 0.0, 8.0)
    assert not rule.armed and math.isinf(rule.update(0.0, 0.0, 8.0))


def test_checkpoint_refusals(tmp_path):
    r = StopSignReader()
    save(str(tmp_path / "stop.pt"), r, {"training": {"command": "test"}})
    back, extra = load(str(tmp_path / "stop.pt"))
    assert extra["training"]["command"] == "test" and back.cfg == r.cfg
    save_lamp(str(tmp_path / "lamp.pt"), LampReader(), {})
    with pytest.raises(ValueError, match="not a stop reader"):
        load(str(tmp_path / "lamp.pt"))
    with pytest.raises(ValueError, match="no stop-reader checkpoint"):
        load(str(tmp_path / "missing.pt"))


def test_labels_are_the_simulators_own():
    from sdv_control.policy.training.stop_sign import frames_of
    from sdv_data.dataset import BagDataset

    f = frames_of(BagDataset(SAMPLE))
    assert int(f["disagree"]) == 0 and f["present"].sum() > 0
    d = f["dist"][f["present"]]
    assert d.min() >= 0.0 and d.max() <= 25.0


def test_train_stop_cli_runs_and_resumes(tmp_path):
    from sdv_control.policy.training.stop_sign import main

    out = tmp_path / "stop"
    base = ["--data", SAMPLE, "--val-data", SAMPLE, "--out", str(out), "--batch", "8", "--samples", "32"]
    base += ["--eval-every", "16", "--threads", "1", "--val-stride", "8"]
    assert main(base) == 0
    last = torch.load(out / "last.pt", weights_only=True)
    assert last["extra"]["step"] == 4 and len(last["extra"]["history"]) == 2
    assert os.path.exists(out / "best.pt")
    assert main(base + ["--resume"]) == 0
    assert main([*base, "--samples", "64", "--resume"]) == 2
    # the evaluation: recall per distance bin over the sign frames, false positives on the rest
    from sdv_control.policy.training.stop_sign import evaluate, frames_of
    from sdv_data.dataset import BagDataset

    ds = BagDataset(SAMPLE)
    f = frames_of(ds)
    res = evaluate(load(str(out / "best.pt"))[0], ds, f, stride=2)
    assert res["sign_frames"] == int(f["present"][::2].sum())
    assert sum(b["frames"] for b in res["recall"].values()) == res["sign_frames"]
    assert 0.0 <= res["false_positive_rate"] <= 1.0 and 0.0 <= res["score"] <= 1.0
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["--data", str(empty), "--val-data", "", "--out", str(tmp_path / "r2")]) == 2
