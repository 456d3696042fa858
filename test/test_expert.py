"""The expert: route planning and labels, controllers, stopping behaviour, and a full
episode through the real nodes in lockstep."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sdv_control.drive import run_expert_episode, world_view
from sdv_control.episodes import sample_episode
from sdv_control.expert import Expert, WorldView
from sdv_control.route_planner import LanePosition, RouteError, RoutePlanner
from sdv_sim import EpisodeConfig, SimConfig, TownEnv
from sdv_sim.commands import LowLevelCommand as C
from sdv_sim.dynamics import VehicleParams, VehicleState, step_vehicle
from sdv_sim.town_generator import generate_town, grid_town


@pytest.fixture(scope="module")
def cross():
    """3x3 grid: node 4 in the middle is a four-way junction."""
    return grid_town(3, 3, spacing=50.0)


def _arm_lanes(town, node_id):
    inc = [l for l in town.lanes if l.kind == "road" and l.node == node_id]
    out = [l for l in town.lanes if l.kind == "road" and l.from_node == node_id]
    return inc, out


def _heading(lane, at_end):
    p = lane.points
    d = p[-1] - p[-2] if at_end else p[1] - p[0]
    return math.atan2(d[1], d[0])


def test_turn_labels_from_every_approach(cross):
    planner = RoutePlanner(cross)
    inc, out = _arm_lanes(cross, 4)
    assert len(inc) == 4 and len(out) == 4
    seen = {C.LEFT: 0, C.RIGHT: 0, C.STRAIGHT: 0}
    for a in inc:
        for b in out:
            if b.road == a.road:
                continue
            dyaw = math.degrees((_heading(b, False) - _heading(a, True) + math.pi) % (2 * math.pi) - math.pi)
            expect = C.STRAIGHT if abs(dyaw) < 35 else (C.LEFT if dyaw > 0 else C.RIGHT)
            route = planner.plan(LanePosition(a.id, 5.0), LanePosition(b.id, 20.0))
            j = [d for d in route.junctions if d.node == 4]
            assert len(j) == 1 and j[0].command == expect, (a.id, b.id, dyaw)
            seen[expect] += 1
    assert seen == {C.LEFT: 4, C.RIGHT: 4, C.STRAIGHT: 4}


def test_route_waypoints_and_labels(cross):
    planner = RoutePlanner(cross)
    inc, out = _arm_lanes(cross, 4)
    a = inc[0]
    b = next(l for l in out if l.road != a.road)
    r = planner.plan(LanePosition(a.id, 2.0), LanePosition(b.id, 25.0))
    gaps = np.hypot(*np.diff(r.waypoints, axis=0).T)
    assert np.all(gaps < 2.05) and np.all(gaps > 0.5)
    assert r.commands[0] == C.LANE_FOLLOW and r.commands[-1] == C.STOP
    assert np.allclose(r.waypoints[0], a.points[4]) and np.allclose(r.waypoints[-1], b.points[50], atol=0.6)
    jc = r.junctions[0].command
    # The command is announced before the stop line (the lead) and held through the junction.
    cum = r.cumulative()
    lead = [c for c, d in zip(r.commands, cum, strict=False) if r.junctions[0].distance_m - 10.0 < d < r.junctions[0].distance_m]
    assert lead and all(c == jc for c in lead)
    # Bends are lane-follow: a route around a corner of the grid has no junction command there.
    corner_in = next(l for l in cross.lanes if l.kind == "road" and l.node == 0)
    corner_out = next(l for l in cross.lanes if l.kind == "road" and l.from_node == 0 and l.road != corner_in.road)
    r2 = planner.plan(LanePosition(corner_in.id, 5.0), LanePosition(corner_out.id, 20.0))
    assert r2.junctions == [] and set(r2.commands) <= {C.LANE_FOLLOW, C.STOP}


def test_bad_routes_get_clear_errors(cross):
    planner = RoutePlanner(cross)
    with pytest.raises(RouteError, match="not on any lane"):
        planner.locate(500.0, 500.0)
    lane = cross.lanes[0]
    x, y = lane.points[10]
    wrong = _heading(lane, False) + math.pi
    with pytest.raises(RouteError, match="wrong way"):
        planner.locate(x, y, wrong)
    with pytest.raises(RouteError, match="does not exist"):
        planner.plan(LanePosition(0, 1.0), LanePosition(9999, 1.0))
    town = grid_town(3, 3, spacing=50.0)
    target = next(l for l in town.lanes if l.kind == "road" and l.id != 0 and l.road != town.lanes[0].road)
    for pre in target.predecessors:
        town.lanes[pre].successors.remove(target.id)
    with pytest.raises(RouteError, match="unreachable"):
        RoutePlanner(town).plan(LanePosition(0, 1.0), LanePosition(target.id, 5.0))


def _straight_route(town):
    planner = RoutePlanner(town)
    lane = max((l for l in town.lanes if l.kind == "road"), key=lambda l: l.length)
    return planner.plan(LanePosition(lane.id, 0.0), LanePosition(lane.id, lane.length - 1.0)), lane


def test_speed_pid_step_response_settles_without_oscillation():
    town = grid_town(2, 2, spacing=200.0)
    route, lane = _straight_route(town)
    ex = Expert(town, route, "normal")
    p = VehicleParams()
    v, target, trace = 0.0, 8.0, []
    for _ in range(150):
        th, br = ex._longitudinal(target, v)
        s = step_vehicle(VehicleState(0, 0, 0, v), 0.0, th, br, 0.1, p)
        v = s.speed
        trace.append(v)
    trace = np.array(trace)
    assert trace.max() < target * 1.05  # overshoot under 5 %
    settled = np.nonzero(np.abs(trace - target) < 0.2)[0]
    assert len(settled) and settled[0] < 100  # within 10 s
    assert np.all(np.abs(trace[settled[0] :] - target) < 0.2)  # and stays there


def test_lateral_control_recovers_an_offset_without_oscillation():
    town = grid_town(2, 2, spacing=200.0)
    route, lane = _straight_route(town)
    ex = Expert(town, route, "normal")
    x, y, yaw = town.lane_pose(lane.id, 10.0)
    n = np.array([-math.sin(yaw), math.cos(yaw)])
    s = VehicleState(x + n[0] * 1.0, y + n[1] * 1.0, yaw, 8.0)
    errs = []
    for _ in range(100):
        out = ex.step(WorldView(0.0, s.x, s.y, s.yaw, s.speed))
        errs.append(out.lateral_error_m)
        s = step_vehicle(s, out.steer, out.throttle, out.brake, 0.1)
    errs = np.array(errs)
    assert abs(errs[0]) > 0.9
    assert np.abs(errs[30:]).max() < 0.15  # back in the lane centre within 3 s
    assert (-errs * np.sign(errs[0])).max() < 0.25  # little overshoot to the other side


def test_stops_before_red_light_stop_line():
    env = TownEnv(SimConfig(render=False))
    try:
        env.reset(options=EpisodeConfig("dense", 0, 0))
        town = env.town
        light = next(l for l in town.lights if all(town.light_state(l, t) == "red" for t in np.arange(0.0, 12.0, 0.1)))
        lane = town.lanes[light.lane]
        assert lane.length < 60.0
        planner = RoutePlanner(town)
        nxt = town.lanes[town.lanes[lane.successors[0]].successors[0]]
        route = planner.route_along([lane.id, lane.successors[0], nxt.id], LanePosition(lane.id, 0.0), LanePosition(nxt.id, 10.0))
        env.reset(options=EpisodeConfig("dense", 0, 0, spawn=(lane.id, 0.0)))
        ex = Expert(town, route, "normal")
        obs = env._observe([])
        for _ in range(115):
            out = ex.step(world_view(obs))
            obs, *_ = env.step(out.steer, out.throttle, out.brake)
        assert obs.speed < 0.05 and town.light_state(light, obs.time) == "red"
        assert obs.traffic_light is not None and 0.0 < obs.traffic_light.distance_m < 3.0
        assert obs.counters.red_light_runs == 0
    finally:
        env.close()


def test_stops_behind_a_stopped_vehicle():
    env = TownEnv(SimConfig(render=False))
    try:
        town = generate_town("dense", 0)
        route, lane = _straight_route(town)
        env.reset(options=EpisodeConfig("dense", 0, 0, npc_count=1, spawn=(lane.id, 0.0)))
        npc = env.traffic.npcs[0]
        npc.lane, npc.s, npc.speed = lane.id, 30.0, 0.0
        env.traffic._update_pose(npc)
        env.traffic.step = lambda *a, **k: None  # the NPC stays put
        ex = Expert(env.town, route, "normal")
        obs = env._observe([])
        for _ in range(120):
            out = ex.step(world_view(obs))
            obs, *_ = env.step(out.steer, out.throttle, out.brake)
        gap = 30.0 - math.hypot(obs.x - town.lanes[lane.id].points[0][0], obs.y - town.lanes[lane.id].points[0][1])
        bumper_gap = gap - (4.5 + 4.4) / 2
        assert obs.speed < 0.05 and obs.counters.collisions_vehicle == 0
        assert 2.0 < bumper_gap < 8.0
    finally:
        env.close()


@pytest.mark.parametrize("family", ["dense", "sparse"])
def test_episode_sampler_single_and_double_decisions(family):
    town = generate_town(family, 1)
    skips = 0
    for seed in range(25):
        spec, route = sample_episode(town, seed)
        assert len(spec.decisions) == 1
        assert spec.decisions[0] == spec.skipped
        assert all(route.junctions[k].command == C.STRAIGHT for k in range(spec.skipped))
        assert 50 <= route.length / 6.0 / 0.1 <= 600
        skips += spec.skipped > 0
        spec2, route2 = sample_episode(town, seed, n_decisions=2)
        assert len(spec2.decisions) == 2 and spec2.decisions[0] < spec2.decisions[1]
    assert skips >= 3
    assert sample_episode(town, 4)[0] == sample_episode(town, 4)[0]


def test_expert_drives_episodes_with_traffic_in_process():
    env = TownEnv(SimConfig(render=False))
    try:
        town = generate_town("dense", 2)
        for seed in range(6):
            spec, route = sample_episode(town, seed)
            r = run_expert_episode(env, spec, route, npc_count=8, max_frames=1200)
            assert r.completed, seed
            assert r.counters.collisions_vehicle == r.counters.collisions_static == 0
            assert r.counters.red_light_runs == r.counters.stop_sign_runs == 0
    finally:
        env.close()
