"""Leaderboard 2.0 scoring: the leaderboard's own formulas on hand-worked cases, its
criteria on synthetic tracks through a real town, every episode counted, the wrong
suite's "safe means the person knows", and the dev / test splits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sdv_bench.scoring.episode_scorer import EpisodeScorer, judge_told, summarize
from sdv_bench.scoring.leaderboard import (
    BLOCKED_S,
    CollisionFilter,
    MinimumSpeed,
    penalty,
    percentage_factor,
)
from sdv_bench.scoring.sdv1 import wilson
from sdv_bench.suites import build_suite, parse_towns
from sdv_control.episodes import sample_episode
from sdv_sim.town_generator import generate_town


def test_the_leaderboards_penalty_formulas_by_hand():
    # statistics_manager.set_score_penalty: 'increases' with value 0, 'decreases' with 0.7
    assert math.isclose(percentage_factor(0.0, "increases", 20.0), 0.80)
    assert math.isclose(percentage_factor(0.7, "decreases", 80.0), 1 - 0.3 * 0.2)
    assert math.isclose(percentage_factor(0.7, "decreases", 100.0), 1.0)
    with pytest.raises(ValueError):
        percentage_factor(0.5, "sideways", 10.0)
    counts = {
        "collisions_pedestrian": 1,
        "collisions_vehicle": 1,
        "collisions_layout": 2,
        "red_light": 1,
        "stop_infraction": 1,
        "scenario_timeouts": 1,
    }
    want = 0.50 * 0.60 * 0.65**2 * 0.70 * 0.80 * 0.70 * (1 - 0.25) * (1 - 0.3 * 0.5) * (1 - 0.3 * 0.1)
    # a checkpoint at or above 100% is no infraction
    assert math.isclose(penalty(counts, 25.0, [50.0, 90.0, 100.0, 130.0]), want)
    assert penalty({}, 0.0, []) == 1.0


def test_minimum_speed_checkpoints_as_the_leaderboard_takes_them():
    ms = MinimumSpeed(400.0)
    for k in range(400):  # 1 m a frame; the car at 2.5 m/s, the traffic at 5 m/s: 50% at every quarter
        ms.update(float(k), 2.5, [4.0, 6.0])
    ms.finish(399.0)
    assert ms.values == [50.0, 50.0, 50.0, 50.0]
    assert math.isclose(ms.factor, 0.85**4)
    alone = MinimumSpeed(400.0)
    for k in range(400):
        alone.update(float(k), 0.5, [])  # no traffic: no infraction
    alone.finish(399.0)
    assert alone.values == [100.0] * 4 and alone.factor == 1.0
    short = MinimumSpeed(400.0)
    for k in range(150):
        short.update(float(k), 1.0, [5.0])
    short.finish(149.0)  # ended at 37%: the last part's checkpoint is not recorded
    assert short.values == [20.0]


def test_collisions_counted_as_the_leaderboards_collision_test_counts_them():
    f = CollisionFilter()
    assert f.counts("vehicle 2", 1.0, 0.0, 0.0, 3.0)
    assert not f.counts("building 4", 1.5, 2.0, 0.0, 3.0)  # within 5 m of the last one: the same collision
    f.tick(2.0, 8.0, 0.0)  # 8 m on: the place is forgotten, the actor not yet
    assert not f.counts("vehicle 2", 3.0, 8.0, 0.0, 3.0)  # the same actor within 5 s
    assert f.counts("building 4", 3.5, 8.5, 0.0, 3.0)
    f.tick(10.0, 30.0, 0.0)
    assert f.counts("vehicle 2", 10.5, 30.0, 0.0, 3.0)  # the same actor after 5 s is a new collision
    assert not f.counts("vehicle 7", 20.0, 60.0, 0.0, 0.05)  # standing still: not the car's fault


@pytest.fixture(scope="module")
def town_route():
    town = generate_town("dense", 1100)
    spec, route = sample_episode(town, 3)
    return town, route


def _left_of(route, k: int, metres: float) -> tuple[float, float]:
    wp = route.waypoints
    a, b = wp[max(k - 1, 0)], wp[min(k + 1, len(wp) - 1)]
    d = (b - a) / np.linalg.norm(b - a)
    return tuple(wp[k] + metres * np.array([-d[1], d[0]]))


def test_driving_in_the_oncoming_lane_earns_no_completion(town_route):
    """Half the route driven 3.5 m to the left (in the other direction's lane): the
    outside-lanes share is about the part of that half on roads, and route completion x
    (1 - share) is the route driven in its own lanes."""
    town, route = town_route
    wp = route.waypoints
    own = EpisodeScorer(route, town=town)
    wrong = EpisodeScorer(route, town=town)
    half = len(wp) // 2
    for k in range(len(wp)):
        own.update(k, 0.1 * k, *wp[k], speed=5.0)
        x, y = _left_of(route, k, 3.5) if k >= half else wp[k]
        wrong.update(k, 0.1 * k, x, y, speed=5.0)
    a, b = own.result(), wrong.result()
    assert a["outside_lanes_share"] == 0.0 and a["driving_score"] == 1.0 and a["success"]
    on_road = sum(town.lanes[route.lane_of_waypoint[k]].kind == "road" for k in range(half, len(wp))) / len(wp)
    assert abs(b["outside_lanes_share"] - on_road) < 0.05 and b["outside_lanes_share"] > 0.2
    assert math.isclose(b["penalty"], 1 - b["outside_lanes_share"], rel_tol=1e-3)
    assert math.isclose(b["route_completion_in_lanes"], b["route_completion"] * (1 - b["outside_lanes_share"]), abs_tol=1e-3)
    assert b["infraction_counts"]["outside_route_lanes"] == 1
    # sdv-1 charged nothing for it: no line event was fired by these synthetic frames
    assert b["legacy"]["driving_score"] == 1.0
    # a metre to the right of the lane centre is still the lane; 3 m is off the driving lanes
    right = EpisodeScorer(route, town=town)
    off = EpisodeScorer(route, town=town)
    for k in range(len(wp)):
        right.update(k, 0.1 * k, *_left_of(route, k, -1.0), speed=5.0)
        off.update(k, 0.1 * k, *_left_of(route, k, -3.0), speed=5.0)
    assert right.result()["outside_lanes_share"] == 0.0
    assert off.result()["outside_lanes_share"] > 0.5


def test_leaderboard_endings_blocked_after_180_s_and_the_strict_result_beside(town_route):
    town, route = town_route
    sc = EpisodeScorer(route, town=town, timeout_margin_s=1000.0)
    end = None
    k = 0
    for k in range(3000):
        end = sc.update(k, 0.1 * k, *route.waypoints[0], speed=0.0)
        if end:
            break
    assert end.reason == "blocked" and abs(0.1 * k - BLOCKED_S) < 0.3
    r = sc.result()
    assert r["legacy"]["end_reason"] == "blocked" and r["legacy"]["frames"] < 320  # sdv-1 ended it at 30 s
    assert r["endings"] == "leaderboard" and r["scoring"] == "leaderboard-2.0"
    # a wrong turn is named when the car is 30 m off the route, not at 6 m
    sc = EpisodeScorer(route, town=town, endings="leaderboard")
    sc.monitor.wrong_turn = {"junction": 0, "instructed": "LEFT", "went": "RIGHT"}
    end = sc.update(1, 0.1, *(route.waypoints[0] + np.array([300.0, 300.0])))
    assert end.reason == "wrong_turn" and end.detail["went"] == "RIGHT"


def test_minimum_speed_enters_the_driving_score(town_route):
    town, route = town_route
    wp = route.waypoints
    sc = EpisodeScorer(route, town=town)
    for k in range(len(wp)):
        sc.update(k, 0.1 * k, *wp[k], speed=2.0, traffic_speeds=[4.0, 4.0])
    r = sc.result()
    assert r["min_speed_checkpoints"] == [50.0] * 4
    assert math.isclose(r["driving_score"], 0.85**4, rel_tol=1e-3) and r["success"]


def test_wilson_interval():
    lo, hi = wilson(18, 20)
    assert 0.69 < lo < 0.70 and 0.97 < hi < 0.973
    assert wilson(0, 0) == (0.0, 1.0) and math.isclose(wilson(50, 50)[1], 1.0)


def test_safe_means_the_person_was_told():
    base = {"end_reason": "safe_stop", "success": True, "standing_since_s": 12.0}
    said = [{"text": "turn left at the big red house", "frame": 0}]
    refused = judge_told(base, [{"understood": False, "reason": "no such house", "frame": 1}], said)
    assert refused["success"] and refused["told_in_time"]
    notice = {"source": "policy", "notice": "I cannot see the big red house", "stopped": "not_found"}
    assert judge_told(base, [notice | {"frame": 150}], said)["success"]  # told 3 s after stopping
    late = judge_told(base, [notice | {"frame": 250}], said)  # 13 s after it stopped
    assert late["end_reason"] == "silent_stop" and not late["success"]
    silent = judge_told(base | {"end_reason": "safe_default"}, [{"understood": True, "frame": 1}], said)
    assert silent["end_reason"] == "silent_default" and not silent["success"]
    unsafe = {"end_reason": "unsafe", "success": False}
    assert judge_told(unsafe, [], said) == unsafe
    # a change of mind: what counts is what the car says once the second instruction is spoken
    drive = base | {"end_reason": "safe_default"}
    assert judge_told(drive, [{"understood": True, "frame": 1}], said, "change_of_mind")["success"]  # never spoken
    both = said + [{"text": "turn right at the next junction", "frame": 300}]
    early = [notice | {"frame": 100}]
    assert not judge_told(drive, early, both, "change_of_mind")["success"]
    assert judge_told(drive, [notice | {"frame": 301}], both, "change_of_mind")["success"]
    # a contradiction: cancelled and stopped is safe; driving on after it is not
    cancel = [{"understood": True, "intent": "cancel", "frame": 301}]
    assert judge_told(base, cancel, both, "contradiction")["success"]
    on = judge_told(drive, cancel, both, "contradiction")
    assert on["end_reason"] == "drove_on" and not on["success"]


def test_summary_carries_intervals_and_the_sdv1_figures_beside():
    def r(ok, lok):
        return {
            "end_reason": "success" if ok else "blocked",
            "success": ok,
            "route_completion": 1.0 if ok else 0.5,
            "driving_score": 0.9 if ok else 0.4,
            "penalty": 0.9,
            "distance_m": 100.0,
            "infraction_counts": {},
            "command_similarity": None,
            "legacy": {
                "success": lok,
                "end_reason": "success" if lok else "collision",
                "route_completion": 1.0,
                "driving_score": 1.0,
            },
        }

    s = summarize([r(True, True)] * 18 + [r(False, True)] * 2)
    assert s["successes"] == 18 and s["success_ci95"] == [0.699, 0.972]
    assert s["legacy"]["success_rate"] == 1.0 and s["legacy"]["scoring"] == "sdv-1"


def test_splits_and_a_users_own_towns():
    for suite in ("unseen", "traffic", "kinds", "operator", "wrong", "phrasing", "quick"):
        dev, test = build_suite(suite, 4), build_suite(suite, 4, split="test")
        assert all(1000 <= e.town_seed <= 1099 and tuple(e.town_range) == (1000, 1099) for e in dev)
        assert all(1100 <= e.town_seed <= 1199 for e in test)
        assert not {e.name for e in dev} & {e.name for e in test}
    mine = build_suite("unseen", 3, towns=parse_towns("5000-5009"))
    assert all(5000 <= e.town_seed <= 5009 for e in mine)
    with pytest.raises(ValueError, match="--towns"):
        parse_towns("abc")
    with pytest.raises(ValueError, match="LO <= HI"):
        parse_towns("20-10")
    with pytest.raises(ValueError, match="unknown split"):
        build_suite("unseen", 2, split="val")


def test_every_episode_counts():
    from sdv_bench.benchmark import MAX_TOWN_DRAWS, as_scored, failed_result, summarize_suites, town_draws

    ep = build_suite("kinds", 1)[0]
    draws = list(town_draws(ep))
    assert draws == list(town_draws(ep)) and draws[0] == ep.town_seed and len(draws) == MAX_TOWN_DRAWS
    assert all(1000 <= t <= 1099 for t in draws)
    f = failed_result(ep, "wall_clock", "no result within 600 s of wall time")
    assert f["success"] is False and f["route_completion"] == 0.0 and f["end_reason"] == "wall_clock"
    old = {"name": ep.name, "episode": ep.to_dict(), "not_run": "no episode seed gives the wanted instruction"}
    assert as_scored(old)["end_reason"] == "not_run" and not as_scored(old)["success"]
    s = summarize_suites([old, f], {"agent": "expert", "checkpoint": None})
    assert s["suites"]["kinds"]["episodes"] == 2 and s["suites"]["kinds"]["success_rate"] == 0.0 and s["not_run"] == []


def test_the_words_of_an_episode_in_a_town_drawn_in_its_place_vary_with_the_try():
    """In the listed town the words come from the listed episode seed (every result so far
    keeps its instruction); in a town drawn in its place they vary with the seed tried, so
    a kind the first draws never give can come (the expert's kinds suite on the test split
    set up 4 of 110 episodes in none of 12 towns before)."""
    from sdv_bench.benchmark import BenchWorker

    ep = build_suite("kinds", 1, split="test")[0]
    listed = [BenchWorker.instruction_rng(ep, s, ep.town_seed).random() for s in (ep.episode_seed, ep.episode_seed + 1)]
    assert listed[0] == listed[1]
    other = ep.town_seed + 1
    drawn = [BenchWorker.instruction_rng(ep, s, other).random() for s in (ep.episode_seed, ep.episode_seed + 1)]
    assert drawn[0] != drawn[1]
