"""The vehicle rule: the segmentation's vehicle pixels, put on the road by the camera's
ground rays, keep the car short of a vehicle in its own path, and of an oncoming one at
a junction; a car in the next lane asks for nothing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sdv_control.policy.rules.vehicle_ahead import (
    DECEL,
    JUNCTION_RANGE_M,
    ONCOMING_EXTRA_M,
    SEE_FRAMES,
    STANDOFF_M,
    VEHICLE_CLASS,
    VehicleAheadRule,
)
from sdv_sim.camera import CameraConfig


def painted(x0: float, x1: float, y0: float, y1: float, w: int = 200, h: int = 88) -> np.ndarray:
    """A 7-class frame whose pixels that see the road between x0..x1 m ahead and y0..y1 m to
    the left (car frame) are vehicle; the rest road."""
    idx, pts, _ = CameraConfig(width=w, height=h).ground
    seg = np.ones(w * h, np.uint8)
    box = (pts[:, 0] >= x0) & (pts[:, 0] <= x1) & (pts[:, 1] >= y0) & (pts[:, 1] <= y1)
    seg[idx[box]] = VEHICLE_CLASS
    return seg.reshape(h, w)


def test_a_vehicle_ahead_in_the_lane_is_found_at_its_distance():
    rule = VehicleAheadRule()
    d = rule.nearest(painted(8.0, 9.5, -0.8, 0.8), steer=0.0)
    assert 8.0 <= d < 8.6
    assert math.isinf(rule.nearest(np.ones((88, 200), np.uint8), 0.0))  # only road
    assert math.isinf(rule.nearest(painted(30.0, 40.0, -0.8, 0.8), 0.0))  # beyond the corridor's reach
    assert math.isinf(rule.nearest(np.ones((44, 100), np.uint8), 0.0))  # a frame of another size: nothing read


def test_a_car_in_the_next_lane_asks_for_nothing_but_an_oncoming_one_at_a_junction_is_kept_off():
    rule = VehicleAheadRule()
    oncoming = painted(5.0, 10.0, 2.6, 4.4)  # the next lane to the left (right-hand traffic)
    assert math.isinf(rule.nearest(oncoming, 0.0))
    path, left = rule.read(oncoming, 0.0, junction=True)
    assert math.isinf(path) and 5.0 <= left < 5.6
    # on the right (a kerb's parked car or a lane alongside) nothing, junction or not
    assert rule.read(painted(5.0, 10.0, -4.4, -2.6), 0.0, junction=True) == (math.inf, math.inf)
    # further than the junction band's reach: nothing
    assert math.isinf(rule.read(painted(JUNCTION_RANGE_M + 1, JUNCTION_RANGE_M + 3, 2.6, 4.4), 0.0, junction=True)[1])


def test_an_oncoming_car_is_kept_off_on_a_junctions_approach_and_nothing_counts_inside_one():
    """On the approach (`junction`) a car in the band is kept ONCOMING_EXTRA_M further off
    than one in the path; inside the junction the rule lets go of everything, the path's
    corridor too (the towns' cars wait for a car inside a junction); away from a junction the
    band asks for nothing."""
    rule = VehicleAheadRule()
    oncoming = painted(9.0, 12.0, 2.6, 4.4)
    for _ in range(SEE_FRAMES):
        cap = rule.update(oncoming, 0.0, 2.0, junction=True)
    assert rule.armed and 9.0 - ONCOMING_EXTRA_M <= rule.distance_m < 9.6 - ONCOMING_EXTRA_M
    assert cap == math.sqrt(2 * DECEL * (rule.distance_m - STANDOFF_M))  # a 9 m gap kept as a 5 m one
    ahead = painted(6.0, 8.0, -0.8, 0.8)
    assert math.isinf(rule.update(ahead, 0.0, 2.0, junction=True, inside=True)) and not rule.armed
    assert math.isinf(rule.distance_m)
    away = VehicleAheadRule()
    for _ in range(SEE_FRAMES + 2):
        assert math.isinf(away.update(oncoming, 0.0, 2.0))
    assert not away.armed


def test_the_corridor_follows_the_steering():
    """A vehicle 10 m ahead and 3 m to the left is out of a straight path and in the one a
    left turn of that curvature drives (bicycle model, y = kappa x^2 / 2)."""
    rule = VehicleAheadRule()
    seg = painted(10.0, 11.0, 2.6, 3.6)
    assert math.isinf(rule.nearest(seg, 0.0))
    kappa = 2 * 3.1 / 10.5**2
    steer = math.atan(kappa * rule.vehicle.wheelbase) / rule.vehicle.max_wheel_angle_rad
    assert 10.0 <= rule.nearest(seg, steer) < 10.6
    assert math.isinf(rule.nearest(seg, -steer))  # turning the other way


def test_the_rule_acts_after_its_frames_caps_to_a_stop_short_of_the_vehicle_and_lets_go():
    rule = VehicleAheadRule()
    seg = painted(12.0, 14.0, -0.8, 0.8)
    caps = [rule.update(seg, 0.0, 6.0) for _ in range(SEE_FRAMES)]
    assert all(math.isinf(c) for c in caps[:-1]) and rule.armed
    d = rule.distance_m
    assert caps[-1] == math.sqrt(2 * DECEL * (d - STANDOFF_M))
    assert rule.decel_needed(6.0) == 36.0 / (2 * (d - STANDOFF_M))
    assert math.isinf(rule.update(np.ones((88, 200), np.uint8), 0.0, 6.0)) and not rule.armed  # it drove on
    assert rule.decel_needed(6.0) == 0.0 and not rule.going
    rule.update(seg, 0.0, 6.0)
    rule.reset()
    assert not rule.armed and math.isinf(rule.distance_m)


def test_the_runner_brakes_for_a_vehicle_its_segmentation_shows_ahead(tmp_path):
    """The runner's own path: with supervised decisions a vehicle 6 m ahead at 5 m/s needs
    more than the planned deceleration, so the runner brakes (and says how far); with the
    rule off it is the network's own doing."""
    import torch
    from test_memory import TINY

    from sdv_control.policy.network import checkpoint as ckpt
    from sdv_control.policy.network.model import ModelV2, PolicyConfig
    from sdv_control.policy.runtime.runner import PolicyRunner

    path = tmp_path / "m.pt"
    torch.manual_seed(0)
    ckpt.save(str(path), ModelV2(PolicyConfig(**TINY, conditioning="memory")), "enc-test", {})
    rgb, seg = np.zeros((88, 200, 3), np.uint8), painted(6.0, 8.0, -0.8, 0.8)
    emb = np.ones(128, np.float32)
    outs = {}
    for on in (True, False):
        r = PolicyRunner(str(path), agent="memory", decision="supervised", rules="vehicle_ahead" if on else "none")
        assert ("vehicle_ahead" in r.rules) == on
        for _ in range(SEE_FRAMES + 1):
            out = r.act(rgb, seg, 5.0, emb, "enc-test", yaw=0.0, instruction_key=1, instruction_text="turn left")
        outs[on] = out
    assert outs[True].brake > 0.1 and outs[True].throttle == 0.0 and outs[True].target_speed == 0.0
    assert outs[True].vehicle_ahead_m is not None and 6.0 <= outs[True].vehicle_ahead_m < 6.6
    assert outs[False].vehicle_ahead_m is None
    assert outs[True].governing == "vehicle_ahead" and outs[False].governing == ""
    # the network's path (decision network) has no rules at all, and asking for one is refused
    r = PolicyRunner(str(path), agent="memory", decision="network")
    assert r.rules == {}
    with pytest.raises(ValueError, match="cannot act under decision network"):
        PolicyRunner(str(path), agent="memory", decision="network", rules="vehicle_ahead")
