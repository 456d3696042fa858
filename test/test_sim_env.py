"""The simulator's Python API: sensors, determinism, dynamics limits and infractions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sdv_sim import CameraConfig, EpisodeConfig, SimConfig, TownEnv
from sdv_sim import semantics as sem
from sdv_sim.dynamics import VehicleParams, VehicleState, step_vehicle
from sdv_sim.geometry import obb_corners, polygons_overlap


@pytest.fixture(scope="module")
def env():
    e = TownEnv(SimConfig(camera=CameraConfig(width=200, height=88)))
    yield e
    e.close()


def test_sensor_shapes_and_classes(env):
    obs, info = env.reset(options=EpisodeConfig("dense", 0, 1, "clear_noon", 3))
    assert info["town"] == "dense-0"
    assert obs.rgb.shape == (88, 200, 3) and obs.rgb.dtype == np.uint8
    assert obs.depth.shape == (88, 200) and obs.depth.dtype == np.float32
    assert obs.semantic.shape == (88, 200) and obs.semantic.dtype == np.uint8
    assert obs.semantic.max() < sem.NUM_CLASSES
    present = set(np.unique(obs.semantic).tolist())
    assert {sem.ROAD, sem.LANE_MARKING, sem.UNLABELED} <= present
    assert (obs.depth > 0).all() and (obs.depth <= 150.0).all()
    # The road straight ahead at the bottom of the image is a few metres away.
    assert 1.0 < obs.depth[-1, 100] < 6.0
    lat, lon, _ = obs.gnss
    assert 48.0 < lat < 48.3 and 11.4 < lon < 11.8


def test_default_camera_sees_buildings_and_reports_them():
    e = TownEnv()
    try:
        obs, _ = e.reset(options=EpisodeConfig("dense", 0, 3))
        assert obs.rgb.shape == (176, 400, 3)
        assert (obs.semantic == sem.BUILDING).any()
        assert obs.visible_buildings
        v = obs.visible_buildings[0]
        assert v.description == e.town.buildings[v.id].description
        assert all(a.distance_m <= b.distance_m for a, b in zip(obs.visible_buildings, obs.visible_buildings[1:], strict=False))
    finally:
        e.close()


def test_same_seeds_same_run():
    def run():
        e = TownEnv(SimConfig(camera=CameraConfig(width=64, height=32)))
        obs, _ = e.reset(options=EpisodeConfig("sparse", 2, 9, "rainy_sunset", 4))
        trace = []
        for k in range(30):
            obs, *_ = e.step(0.05 * math.sin(k / 5), 0.5, 0.0)
            trace.append((obs.x, obs.y, obs.yaw, obs.rgb.tobytes(), obs.gnss))
        e.close()
        return trace

    assert run() == run()


def test_bad_episode_config_names_choices(env):
    with pytest.raises(ValueError, match="dense, sparse"):
        env.reset(options=EpisodeConfig(family="nowhere"))
    with pytest.raises(ValueError, match="clear_noon"):
        env.reset(options=EpisodeConfig(weather="monsoon"))
    with pytest.raises(ValueError, match="non-negative"):
        env.reset(options=EpisodeConfig(npc_count=-2))


def test_nan_and_out_of_range_controls_are_counted(env):
    obs, _ = env.reset(options=EpisodeConfig("dense", 0, 2))
    obs, *_ = env.step(float("nan"), 0.5, 0.0)
    assert obs.counters.invalid_controls == 1 and obs.control == (0.0, 0.0, 1.0)
    assert any(e.kind == "invalid_control" for e in obs.events)
    obs, *_ = env.step(3.0, 2.0, -1.0)
    assert obs.counters.clamped_controls == 1 and obs.control == (1.0, 1.0, 0.0)
    obs, *_ = env.step(None, "x", 0)
    assert obs.counters.invalid_controls == 2


def test_vehicle_limits():
    p = VehicleParams()
    s = VehicleState(0, 0, 0)
    for _ in range(300):
        s = step_vehicle(s, 0.0, 1.0, 0.0, 0.1, p)
    assert 25.0 < s.speed < p.top_speed  # engine authority fades: no runaway speed
    v0 = s.speed
    s = step_vehicle(s, 0.0, 0.0, 1.0, 0.1, p)
    assert 0.6 < (v0 - s.speed) < 0.9  # ~8 m/s^2 braking
    s = step_vehicle(s, 1.0, 0.3, 0.0, 0.1, p)
    assert abs(s.wheel_angle) <= p.max_steer_rate_rad_s * 0.1 + 1e-9  # steering rate limit
    for _ in range(20):
        s = step_vehicle(s, 1.0, 0.3, 0.0, 0.1, p)
    assert abs(s.yaw_rate * s.speed) <= p.max_lateral_accel + 1e-6  # friction cap
    stop = VehicleState(0, 0, 0, speed=1.0)
    for _ in range(20):
        stop = step_vehicle(stop, 0, 0, 1.0, 0.1, p)
    assert stop.speed == 0.0  # no reversing under braking


def test_scripted_collision_with_building_stops_the_car(env):
    env.reset(options=EpisodeConfig("dense", 0, 0))
    b = env.town.buildings[0]
    cx, cy = b.center
    fx, fy = b.front
    x0, y0, x1, y1 = b.footprint
    half = abs(fx) * (x1 - x0) / 2 + abs(fy) * (y1 - y0) / 2
    env.state = VehicleState(cx + fx * (half + 5.0), cy + fy * (half + 5.0), math.atan2(-fy, -fx), 4.0)
    kinds = []
    for _ in range(40):
        obs, *_ = env.step(0.0, 0.6, 0.0)
        kinds += [(e.kind, e.detail) for e in obs.events]
    assert ("collision", f"building {b.id}") in kinds
    assert kinds.count(("collision", f"building {b.id}")) == 1  # onset, not every frame
    assert obs.counters.collisions_static == 1 and obs.speed < 1.0


def test_scripted_lane_invasion_and_off_road(env):
    env.reset(options=EpisodeConfig("dense", 0, 0))
    road = max(env.town.roads, key=lambda r: r.length)
    lane = next(l for l in env.town.lanes if l.road == road.id)
    x, y, yaw = env.town.lane_pose(lane.id, 3.0)
    env.state = VehicleState(x, y, yaw, 8.0)
    kinds = []
    for k in range(25):
        obs, *_ = env.step(0.35 if k < 5 else 0.0, 0.3, 0.0)
        kinds += [(e.kind, e.detail) for e in obs.events]
    assert ("lane_invasion", "center_line") in kinds
    env.state = VehicleState(x, y, yaw, 8.0)
    kinds = []
    for k in range(25):
        obs, *_ = env.step(-0.4 if k < 5 else 0.0, 0.3, 0.0)
        kinds += [e.kind for e in obs.events]
    assert "off_road" in kinds and ("lane_invasion") in kinds


def _red_for_3s(town):
    """An approach whose light is red for the whole next 3 s, and its lane."""
    light = next(l for l in town.lights if all(town.light_state(l, t) == "red" for t in np.arange(0.0, 3.0, 0.1)))
    return light, town.lanes[light.lane]


def test_red_light_run_and_light_ground_truth(env):
    env.reset(options=EpisodeConfig("dense", 0, 0))
    town = env.town
    light, lane = _red_for_3s(town)
    x, y, yaw = town.lane_pose(lane.id, lane.length - 12.0)
    env.state = VehicleState(x, y, yaw, 9.0)
    obs = env._observe([])
    assert obs.traffic_light is not None and obs.traffic_light.state == "red"
    assert 8.0 < obs.traffic_light.distance_m < 11.0
    kinds = []
    for _ in range(25):
        obs, *_ = env.step(0.0, 0.3, 0.0)
        kinds += [e.kind for e in obs.events]
    assert kinds.count("red_light") == 1 and obs.counters.red_light_runs == 1


def test_stopping_at_red_is_not_an_infraction(env):
    env.reset(options=EpisodeConfig("dense", 0, 0))
    town = env.town
    light, lane = _red_for_3s(town)
    x, y, yaw = town.lane_pose(lane.id, lane.length - 20.0)
    env.state = VehicleState(x, y, yaw, 6.0)
    for _ in range(25):
        obs, *_ = env.step(0.0, 0.0, 0.5)
    assert obs.counters.red_light_runs == 0 and obs.speed == 0.0


def test_npcs_never_overlap_each_other_and_stop_for_red():
    e = TownEnv(SimConfig(render=False))
    try:
        e.reset(options=EpisodeConfig("dense", 1, 4, npc_count=14))
        town = e.traffic.town
        red_runs = 0
        travelled = np.zeros(14)
        for _ in range(600):
            before = {n.id: n.lane for n in e.traffic.npcs}
            pos = np.array([(n.x, n.y) for n in e.traffic.npcs])
            e.step(0.0, 0.0, 1.0)
            fps = e.traffic.footprints()
            travelled += np.hypot(*(np.array([(n.x, n.y) for n in e.traffic.npcs]) - pos).T)
            for i in range(len(fps)):
                for j in range(i + 1, len(fps)):
                    a, b = fps[i], fps[j]
                    if math.hypot(a[0] - b[0], a[1] - b[1]) < 5.0:
                        assert not polygons_overlap(obb_corners(*a), obb_corners(*b)), (i, j)
            for n in e.traffic.npcs:
                if before[n.id] != n.lane and town.lanes[n.lane].kind == "connector":
                    lt = town.lights_by_lane.get(before[n.id])
                    if lt is not None and town.light_state(lt, e.time) == "red":
                        red_runs += 1
        assert red_runs == 0
        assert (travelled > 30.0).all(), travelled  # nobody deadlocks for a minute
    finally:
        e.close()
