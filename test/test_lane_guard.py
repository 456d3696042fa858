"""The lane guard: on a turn's exit, the outside line the segmentation shows, put on the
road by the camera's ground rays, is kept MARGIN_M clear of the car's side by steering
further into the turn; before a turn is well under way, on the inside, or where the line
is clear, the network's steering stands."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sdv_control.policy.rules.lane_guard import (
    AFTER_FRAMES,
    FROM_DEG,
    LANE_MARKING_CLASS,
    MARGIN_M,
    MAX_EXTRA_STEER,
    SIDEWALK_CLASS,
    LaneExitGuard,
)
from sdv_sim.camera import CameraConfig

HALF = 1.9 / 2.0  # the car's half width (sdv_sim.dynamics.VehicleParams)


def exit_line(out_m: float, side: str = "LEFT", turned: float = 50.0, cls: int = LANE_MARKING_CLASS, width_m: float = 0.15):
    """A 7-class frame of road with one line of the exit road of a `side` turn `turned`
    degrees under way (the exit road square to the heading the turn began on), `out_m`
    from the car's centre across that road, outward (to the right of its direction in a
    left turn, to the left in a right turn; negative: inward), `width_m` wide, 1-15 m ahead."""
    idx, pts, _ = CameraConfig(width=200, height=88).ground
    phi = math.radians(90.0 - turned)
    sign = 1.0 if side == "LEFT" else -1.0
    across = pts[:, 0] * math.sin(phi) - sign * pts[:, 1] * math.cos(phi)
    seg = np.ones(200 * 88, np.uint8)
    on = (np.abs(across - out_m) <= width_m / 2) & (pts[:, 0] > 1.0) & (pts[:, 0] < 15.0)
    seg[idx[on]] = cls
    return seg.reshape(88, 200)


def line_at(left_m: float, cls: int = LANE_MARKING_CLASS) -> np.ndarray:
    """A line parallel to the car, `left_m` to its left (negative: its right): the exit
    road's line once the car is square with it."""
    return exit_line(-left_m, "LEFT", 90.0, cls)


def guarding(side: str) -> LaneExitGuard:
    g = LaneExitGuard()
    g.update(line_at(0.0, cls=1), 0.0, side, FROM_DEG + 5 if side == "LEFT" else -(FROM_DEG + 5))
    assert g.side == side
    return g


def test_the_outside_line_of_a_turns_exit_is_measured_where_the_car_comes_square_with_it():
    g = LaneExitGuard()
    # square with the exit road (nothing left to turn): the clearance is the line's distance from the car's side
    clear, extra = g.clearance(exit_line(HALF + 0.6, turned=90.0), 0.0, "LEFT", 90.0)
    assert 0.5 <= clear <= 0.65 and extra == 0.0
    # 40 degrees still to go on a steering of 0.5: the car swings R (1 - cos 40) further out
    kappa = math.tan(0.5 * math.radians(35.0)) / 2.7
    swing = (1 - math.cos(math.radians(40.0))) / kappa
    clear, extra = g.clearance(exit_line(HALF + swing + 0.6), 0.5, "LEFT", 50.0)
    assert 0.45 <= clear <= 0.7 and extra == 0.0
    clear, extra = g.clearance(exit_line(HALF + swing), 0.5, "LEFT", 50.0)  # it would end on the line
    assert -0.1 <= clear <= 0.1 and extra > 0.0
    # a line inward of the car (the exit road's centre line in a left turn) is not looked at
    assert g.clearance(exit_line(-(HALF + 0.1)), 0.5, "LEFT", 50.0) == (math.inf, 0.0)
    # a right turn's outside is the centre line; sidewalk there is not a line
    assert g.clearance(exit_line(HALF + 0.5, "RIGHT"), -0.5, "RIGHT", 50.0)[1] > 0.0
    wide = exit_line(HALF + 1.5, "RIGHT", cls=SIDEWALK_CLASS, width_m=2.0)
    assert g.clearance(wide, -0.5, "RIGHT", 50.0) == (math.inf, 0.0)
    # a left turn's outside is the road's edge: sidewalk counts
    assert g.clearance(exit_line(HALF + 1.5, cls=SIDEWALK_CLASS, width_m=2.0), 0.5, "LEFT", 50.0)[1] > 0.0
    # steering out of the turn never comes square: any outside line in view asks for more
    assert g.clearance(exit_line(HALF + 3.0), -0.1, "LEFT", 50.0)[1] > 0.0
    assert g.clearance(np.ones((44, 100), np.uint8), 0.0, "LEFT", 50.0) == (math.inf, 0.0)  # another size: nothing read


@pytest.mark.parametrize("side, sign", [("LEFT", 1.0), ("RIGHT", -1.0)])
def test_an_exit_that_would_cross_the_line_is_steered_clear_and_a_clear_one_is_left_alone(side, sign):
    g = guarding(side)
    turned = sign * (FROM_DEG + 10)
    near = exit_line(HALF + 1.8, side)  # square with the exit road on 0.4 of steering the car would cross this line
    out = g.update(near, 0.4 * sign, side, turned)
    assert sign * (out - 0.4 * sign) > 0.0 and abs(out - 0.4 * sign) <= MAX_EXTRA_STEER + 1e-9
    assert g.added == pytest.approx(out - 0.4 * sign)
    # on the steering it asked for, the line is (nearly) MARGIN_M clear where the car comes square
    assert g.clearance(near, out, side, FROM_DEG + 10)[0] >= MARGIN_M - 0.1
    # an outside line well clear: the network's steering stands
    assert g.update(exit_line(HALF + 3.5, side), 0.4 * sign, side, turned) == 0.4 * sign
    assert g.added == 0.0
    # square with the exit road already: nothing added, however close the line
    assert g.update(exit_line(HALF + 0.1, side, 89.0), 0.1 * sign, side, sign * 89.0) == 0.1 * sign


def test_the_guard_waits_for_the_turn_and_lets_go_after_it():
    g = LaneExitGuard()
    near = exit_line(HALF + 1.0)
    # lane following, or a turn not yet FROM_DEG on: nothing is guarded
    assert g.update(near, 0.1, "LANE_FOLLOW", 0.0) == 0.1 and g.side is None
    assert g.update(near, 0.1, "LEFT", FROM_DEG - 5) == 0.1 and g.side is None
    assert g.update(near, 0.1, "LEFT", None) == 0.1  # no steady heading yet
    # a right turn's yaw does not arm a left guard
    assert g.update(near, 0.1, "LEFT", -(FROM_DEG + 5)) == 0.1 and g.side is None
    assert g.update(near, 0.1, "LEFT", FROM_DEG + 10) > 0.1 and g.side == "LEFT"
    # the branch left (lane following): still guarded for AFTER_FRAMES
    for _ in range(AFTER_FRAMES):
        assert g.update(near, 0.1, "LANE_FOLLOW", FROM_DEG + 10) > 0.1
    assert g.update(near, 0.1, "LANE_FOLLOW", FROM_DEG + 10) == 0.1 and g.side is None
    g.update(near, 0.1, "LEFT", FROM_DEG + 10)
    g.reset()
    assert g.side is None and g.update(near, 0.1, "LANE_FOLLOW", FROM_DEG + 10) == 0.1


def test_steering_is_never_eased_out_of_the_turn_and_stays_in_range():
    g = guarding("LEFT")
    out = g.update(exit_line(HALF + 1.2), 0.95, "LEFT", FROM_DEG + 5)
    assert 0.95 <= out <= 1.0
    g = guarding("RIGHT")
    assert -1.0 <= g.update(exit_line(HALF + 1.2, "RIGHT"), -0.95, "RIGHT", -(FROM_DEG + 5)) <= -0.95


def test_the_runner_steers_a_left_turns_exit_clear_of_the_edge_line_only_with_the_guard(tmp_path):
    """The runner's own path: with supervised decisions, the LEFT branch driven and the car
    50 degrees from its last steady heading, an edge line 0.1 m off its right side adds
    steering to the left (and says how clear the line is); with the guard off the
    network's steering is driven as it came."""
    import torch
    from test_memory import TINY

    from sdv_control.policy.network import checkpoint as ckpt
    from sdv_control.policy.network.model import ModelV2, PolicyConfig
    from sdv_control.policy.runtime.runner import PolicyRunner

    path = tmp_path / "m.pt"
    torch.manual_seed(0)
    ckpt.save(str(path), ModelV2(PolicyConfig(**TINY, conditioning="memory")), "enc-test", {})
    rgb, seg = np.zeros((88, 200, 3), np.uint8), exit_line(HALF + 1.0)
    emb = np.ones(128, np.float32)
    outs = {}
    for on in (True, False):
        r = PolicyRunner(str(path), agent="memory", decision="supervised", rules="lane_guard" if on else "none")
        assert ("lane_guard" in r.rules) == on
        r._counted = lambda choice: "LEFT"  # the turn branch, as a counted step would choose it
        for _ in range(12):  # a steady heading first
            r.act(rgb, seg, 4.0, emb, "enc-test", yaw=0.0, instruction_key=1, instruction_text="turn left")
        outs[on] = r.act(rgb, seg, 4.0, emb, "enc-test", yaw=math.radians(50.0), instruction_key=1, instruction_text="turn left")
    assert outs[True].lane_clearance_m is not None and outs[True].lane_clearance_m < MARGIN_M
    assert outs[True].steer_added > 0.0
    assert outs[True].steer == pytest.approx(outs[False].steer + outs[True].steer_added, abs=1e-5)
    assert outs[False].lane_clearance_m is None and outs[False].steer_added == 0.0
