"""The benchmark: penalty arithmetic, every end reason from a scripted agent in the
simulator, the suites, and sdv-benchmark end to end with the expert over real rclpy
(determinism, resume after a killed worker, refusals)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from sdv_bench.scoring.episode_scorer import EpisodeScorer, summarize
from sdv_bench.scoring.sdv1 import PENALTY, km_per_infraction, score
from sdv_bench.suites import SUITES, build_suite, read_phrasings
from sdv_control.episodes import sample_episode
from sdv_sim.town_generator import generate_town


def test_penalty_arithmetic_on_a_hand_made_episode():
    counters = {
        "collisions_vehicle": 1,
        "collisions_static": 0,
        "red_light_runs": 2,
        "stop_sign_runs": 1,
        "lane_invasions": 2,
        "off_road": 1,
    }
    s = score(0.8, counters)
    want = 0.60 * 0.70**2 * 0.80 * 0.95**3
    assert math.isclose(s.penalty, want) and math.isclose(s.driving_score, 0.8 * want)
    assert s.infractions == 7
    assert score(1.0, {}).driving_score == 1.0
    assert km_per_infraction(2500.0, 5) == (0.5, False) and km_per_infraction(2500.0, 0) == (2.5, True)
    assert PENALTY["collisions_static"] == 0.65


def _straight_route():
    town = generate_town("dense", 1100)
    return sample_episode(town, 3)[1]


def test_scorer_ends_on_collision_and_counts_infractions_with_their_place():
    route = _straight_route()
    sc = EpisodeScorer(route, endings="strict")
    x, y = route.waypoints[0]
    assert sc.update(1, 0.1, x, y, [("lane_invasion", "center_line")]) is None
    end = sc.update(2, 0.2, x, y, [("collision", "vehicle 3")])
    assert end.reason == "collision"
    r = sc.result()
    leg = r["legacy"]
    assert leg["infraction_counts"]["collisions_vehicle"] == 1 and leg["infraction_counts"]["lane"] == 1
    assert [i["kind"] for i in r["infractions"]] == ["lane_invasion", "collision"]
    assert r["infractions"][1]["frame"] == 2 and r["infractions"][1]["x"] == round(x, 1)
    assert math.isclose(leg["penalty"], 0.60 * 0.95, rel_tol=1e-3)
    # leaderboard 2.0: a lane touch is no event of its own; the collision is 0.60
    assert r["infraction_counts"]["collisions_vehicle"] == 1 and math.isclose(r["penalty"], 0.60)


def test_scorer_timeout_blocked_deviation_and_success_on_synthetic_tracks():
    route = _straight_route()
    wp = route.waypoints
    sc = EpisodeScorer(route, endings="strict")
    end = None
    for k in range(len(wp)):  # drive the route exactly, 1 m per frame step
        end = sc.update(k, 0.1 * k, *wp[k])
        if end:
            break
    assert end.reason == "success" and sc.result()["route_completion"] == 1.0
    sc = EpisodeScorer(route, endings="strict")
    for k in range(400):  # stand at the start: blocked after 30 s
        end = sc.update(k, 0.1 * k, *wp[0])
        if end:
            break
    assert end.reason == "blocked" and 29.5 < 0.1 * k < 31
    # Standing at a red light pauses the clock instead of resetting it.
    sc = EpisodeScorer(route, endings="strict")
    for k in range(1000):
        end = sc.update(k, 0.1 * k, *wp[0], waiting=(k // 100) % 2 == 1)
        if end:
            break
    assert end.reason == "blocked" and 59 < 0.1 * k < 61
    sc = EpisodeScorer(route, endings="strict")
    for k in range(5000):  # waiting at a red light is not blocked; the clock still runs
        end = sc.update(k, 0.1 * k, *wp[0], waiting=True)
        if end:
            break
    assert end.reason == "timeout" and abs(0.1 * k - (route.length / 2 + 30)) < 0.2
    sc = EpisodeScorer(route, endings="strict")
    far = wp[0] + np.array([200.0, 200.0])
    assert sc.update(1, 0.1, *far).reason == "route_deviation"


def test_summaries_of_results():
    rs = [
        {
            "end_reason": "success",
            "route_completion": 1.0,
            "driving_score": 1.0,
            "penalty": 1.0,
            "distance_m": 300.0,
            "infraction_counts": {"lane": 0},
            "command_similarity": 0.9,
        },
        {
            "end_reason": "wrong_turn",
            "route_completion": 0.5,
            "driving_score": 0.35,
            "penalty": 0.7,
            "distance_m": 200.0,
            "infraction_counts": {"red_light_runs": 1},
            "command_similarity": None,
        },
    ]
    s = summarize(rs)
    assert s["success_rate"] == 0.5 and s["route_completion"] == 0.75 and s["km_per_infraction"] == 0.5
    assert s["end_reasons"] == {"success": 1, "wrong_turn": 1} and s["command_similarity"] == 0.9


class _Scripted:
    """A scripted agent for the in-process closed loop."""

    name = "scripted"

    def __init__(self, mode: str):
        self.mode = mode

    def reset(self, env, spec, route, instruction):
        from sdv_control.expert import Expert
        from sdv_control.noise import SteeringNoise

        r = route
        if self.mode == "wrong_turn":
            r = wrong_route(env.town, spec, route)
        self.expert = Expert(
            env.town, r, "normal", SteeringNoise(np.random.default_rng(0), enabled=False), env.config.dt, env.config.vehicle
        )
        self.k = 0

    def act(self, obs):
        from sdv_control.drive import world_view

        self.k += 1
        if self.mode == "still":
            return (0.0, 0.0, 1.0), None
        if self.mode == "crash":
            return (-0.6, 0.6, 0.0), None  # into the buildings on the right
        w = world_view(obs)
        if self.mode == "blind":  # the expert, blind to other cars
            w = w.__class__(**{f: (() if f == "npcs" else getattr(w, f)) for f in w.__dataclass_fields__})
        out = self.expert.step(w)
        steer, thr, br = out.executed
        if self.mode == "weave":
            steer = float(np.clip(steer + 0.25 * math.sin(self.k / 6.0), -1, 1))
        return (steer, thr, br), "LANE_FOLLOW"


def wrong_route(town, spec, route):
    """The same start, but at the decision junction another way out."""
    from sdv_control.route_planner import LanePosition, RoutePlanner

    lanes = list(spec.lanes)
    dec = route.junctions[spec.decisions[0]]
    i = lanes.index(dec.connector)
    approach = town.lanes[lanes[i - 1]]
    other = [c for c in approach.successors if c != dec.connector][0]
    exit_lane = town.lanes[other].successors[0]
    new = lanes[:i] + [other, exit_lane]
    return RoutePlanner(town).route_along(new, spec.start, LanePosition(exit_lane, min(20.0, town.lanes[exit_lane].length - 1)))


@pytest.fixture(scope="module")
def env():
    from sdv_sim.camera import CameraConfig
    from sdv_sim.sim_env import SimConfig, TownEnv

    return TownEnv(SimConfig(camera=CameraConfig(width=96, height=48)))


@pytest.mark.parametrize(
    "mode, want, seed, npcs",
    [("still", "blocked", 5, 0), ("crash", "collision", 3, 0), ("blind", "collision", 6, 12), ("wrong_turn", "wrong_turn", 3, 0)],
)
def test_each_end_reason_from_a_scripted_agent(env, mode, want, seed, npcs):
    from sdv_bench.closed_loop import EpisodeCase, run_episode

    case = EpisodeCase("dense", 1100, seed, "clear_noon", npcs)
    r = run_episode(env, case, _Scripted(mode), max_frames=1200, endings="strict")
    assert r["end_reason"] == want, (r["end_reason"], r["end_detail"])
    leg = r["legacy"]
    assert leg["end_reason"] == want
    if mode == "crash":
        assert leg["infraction_counts"]["collisions_static"] == 1 and r["end_detail"]["with"].startswith("building")
        assert math.isclose(leg["penalty"], 0.65 * 0.95 ** leg["infraction_counts"]["lane"], rel_tol=1e-3)
        assert r["infraction_counts"]["collisions_layout"] == 1
    if mode == "blind":
        assert leg["infraction_counts"]["collisions_vehicle"] == 1 and r["end_detail"]["with"].startswith("vehicle")
        assert math.isclose(leg["penalty"], 0.60 * 0.95 ** leg["infraction_counts"]["lane"], rel_tol=1e-3)
        assert r["infraction_counts"]["collisions_vehicle"] == 1
    if want == "wrong_turn":
        d = r["end_detail"]
        assert d["instructed"] != d["went"] and d["instructed"] in ("LEFT", "RIGHT", "STRAIGHT")
        assert 0 < r["route_completion"] < 1


def test_weaving_costs_lane_factor_but_still_arrives(env):
    from sdv_bench.closed_loop import EpisodeCase, run_episode

    r = run_episode(env, EpisodeCase("dense", 1100, 3, "clear_noon", 0), _Scripted("weave"), max_frames=1500)
    n = r["legacy"]["infraction_counts"]["lane"]
    assert n >= 1 and math.isclose(r["legacy"]["penalty"], 0.95**n, rel_tol=1e-3)
    assert r["end_reason"] == "success" and r["command_similarity"] is not None
    # leaderboard 2.0 charges the distance out of the lane, not the touches
    share = r["outside_lanes_share"]
    assert 0 <= share < 0.5 and math.isclose(r["penalty"], (1 - share) * r["min_speed_factor"], rel_tol=2e-3)


def test_a_collision_does_not_end_a_leaderboard_route_and_the_strict_result_is_kept_beside(env):
    from sdv_bench.closed_loop import EpisodeCase, run_episode

    r = run_episode(env, EpisodeCase("dense", 1100, 6, "clear_noon", 12), _Scripted("blind"), max_frames=1500)
    assert r["legacy"]["end_reason"] == "collision" and not r["legacy"]["success"]
    assert r["end_reason"] != "collision" and r["infraction_counts"]["collisions_vehicle"] >= 1
    assert not r["success"]  # the route's end reached with a collision is no success
    assert r["legacy"]["frames"] < r["frames"] and r["scoring"] == "leaderboard-2.0"


def test_suites_are_deterministic_and_sized():
    for s in SUITES:
        a, b = build_suite(s, 3), build_suite(s, 3)
        assert a == b and len({e.name for e in a}) == len(a)
    assert len(build_suite("unseen", 25)) == 100
    assert all(1000 <= e.town_seed <= 1099 for e in build_suite("unseen", 25))  # dev, the default
    assert all(1100 <= e.town_seed <= 1199 for e in build_suite("unseen", 25, split="test"))
    assert {e.cell for e in build_suite("kinds", 2)} == {"simple", "building", "skip", "ordinal", "two_step"}
    th = build_suite("thesis", 2, train_families=["dense", "sparse"])
    assert {e.cell for e in th} == {"dense->dense", "dense->sparse", "sparse->sparse", "sparse->dense"}
    assert all(e.town_seed <= 99 for e in th if e.cell in ("dense->dense", "sparse->sparse"))
    th_test = build_suite("thesis", 2, train_families=["dense", "sparse"], split="test")
    assert all(100 <= e.town_seed <= 199 for e in th_test if e.cell in ("dense->dense", "sparse->sparse"))
    with pytest.raises(ValueError, match="unknown suite"):
        build_suite("nope")


def test_phrasings_file(tmp_path):
    f = tmp_path / "p.tsv"
    f.write_text("# mine\nLEFT\tswing left by {place}\n\nRIGHT\tgo right at {place}\n")
    assert read_phrasings(str(f)) == [("LEFT", "swing left by {place}"), ("RIGHT", "go right at {place}")]
    assert len([e for e in build_suite("phrasing", 5, phrasings=read_phrasings(str(f))) if e.wording == "custom"]) == 8
    f.write_text("UP\tfly {place}\n")
    with pytest.raises(ValueError, match=":1: expected ACTION"):
        read_phrasings(str(f))
    f.write_text("LEFT\tgo {where}\n")
    with pytest.raises(ValueError):
        read_phrasings(str(f))
    f.write_text("RIGHT\thang a right up ahead\n")  # it names its own place: said at the next junction
    assert read_phrasings(str(f)) == [("RIGHT", "hang a right up ahead")]
    f.write_text("RIGHT\t \n")
    with pytest.raises(ValueError, match=":1: expected ACTION"):
        read_phrasings(str(f))


def _strip(summary: dict) -> dict:
    s = json.loads(json.dumps(summary))
    s.pop("wall_s", None)
    for e in s["episodes"]:
        for k in ("wall_s",):
            e.pop(k, None)
        for t in e.get("told", []):
            t.pop("frame", None)  # when an asynchronous answer was heard: wall-clock timing, not a score
    return s


def test_quick_suite_with_the_expert_is_deterministic_and_resumes_after_a_killed_worker(tmp_path, monkeypatch):
    from conftest import reserved_domain

    from sdv_bench.benchmark import main

    base = [
        "--agent",
        "expert",
        "--suite",
        "quick",
        "--episodes",
        "1",
        "--workers",
        "1",
        "--no-report",
        "--domain-base",
        str(reserved_domain(16)),
    ]
    assert main(base + ["--out", str(tmp_path / "a"), "--json", str(tmp_path / "a.json")]) == 0
    a = json.loads((tmp_path / "a.json").read_text())
    q = a["suites"]["quick"]
    assert q["episodes"] == 2 and q["success_rate"] == 1.0 and q["driving_score"] == 1.0
    assert all(e["lockstep_timeouts"] == 0 for e in a["episodes"])
    assert q["command_similarity"] > 0.8
    # Same suite again, with the worker killed at the start of the second episode: it is redone.
    second = sorted(e["name"] for e in a["episodes"])[1]
    monkeypatch.setenv("SDV_BENCH_KILL_ONCE", f"{second}:{tmp_path / 'killed'}")
    assert main(base + ["--out", str(tmp_path / "b"), "--json", str(tmp_path / "b.json")]) == 0
    assert (tmp_path / "killed").exists()
    b = json.loads((tmp_path / "b.json").read_text())
    assert _strip(a)["episodes"] == _strip(b)["episodes"] or [e["name"] for e in _strip(a)["episodes"]] == [
        e["name"] for e in _strip(b)["episodes"]
    ]
    assert _strip(a)["suites"] == _strip(b)["suites"]
    # Resume: nothing left to run, the scores are kept.
    assert main(base + ["--out", str(tmp_path / "b"), "--json", str(tmp_path / "c.json")]) == 0
    assert _strip(json.loads((tmp_path / "c.json").read_text()))["suites"] == _strip(b)["suites"]


def test_bad_arguments_name_the_choices(tmp_path, capsys):
    from sdv_bench.benchmark import main

    assert main(["--agent", "robot"]) == 2
    assert "choose one of expert, policy" in capsys.readouterr().err
    assert main(["--agent", "expert", "--suite", "nope"]) == 2
    assert "choose one of quick" in capsys.readouterr().err
    junk = tmp_path / "x.pt"
    junk.write_bytes(b"junk")
    assert main(["--agent", "policy", "--checkpoint", str(junk)]) == 2
    assert "cannot read policy checkpoint" in capsys.readouterr().err
    assert main(["--agent", "expert", "--workers", "20", "--domain-base", "95"]) == 2
    assert main(["--agent", "expert", "--suite", "quick", "--only", "no-such-*", "--out", str(tmp_path / "o")]) == 2
    assert "no episode of quick matches no-such-*" in capsys.readouterr().err


def test_side_by_side_runs_never_share_a_ros_domain():
    from sdv_bench.domains import claim_domains

    a, la = claim_domains(95, 2)
    b, lb = claim_domains(95, 2)
    try:
        assert len(set(a) | set(b)) == 4 and max(a + b) <= 101
        with pytest.raises(RuntimeError, match="free ROS domains"):
            claim_domains(95, 4)
    finally:
        for f in la + lb:
            f.close()


def test_compare_puts_agents_side_by_side_on_common_episodes(tmp_path):
    from sdv_bench.compare import main, wilson

    def ep(name, suite, cell, ok):
        return {
            "name": name,
            "success": ok,
            "driving_score": 1.0 if ok else 0.2,
            "route_completion": 1.0,
            "distance_m": 100.0,
            "infraction_counts": {"lane": 0 if ok else 1},
            "episode": {"suite": suite, "cell": cell},
        }

    a = {
        "episodes": [
            ep("e1", "unseen", "test_towns", True),
            ep("e2", "unseen", "test_towns", False),
            ep("e3", "kinds", "skip", True),
        ]
    }
    b = {
        "episodes": [
            ep("e1", "unseen", "test_towns", True),
            ep("e2", "unseen", "test_towns", True),
            {"name": "e3", "not_run": "x", "episode": {}},
        ]
    }
    (tmp_path / "a.json").write_text(json.dumps(a))
    (tmp_path / "b.json").write_text(json.dumps(b))
    assert main([f"cil={tmp_path / 'a.json'}", f"modelv2={tmp_path / 'b.json'}", "--md", str(tmp_path / "t.md")]) == 0
    text = (tmp_path / "t.md").read_text()
    assert text.startswith("2 episodes that every agent ran")  # e3 was not run by b: left out
    assert "| cil | 0.50 / 60 |" in text and "| modelv2 | 1.00 / 100 |" in text and "0.88 / 0.64" in text
    lo, hi = wilson(5, 10)
    assert 0.23 < lo < 0.24 and 0.76 < hi < 0.77
    assert main([str(tmp_path / "missing.json")]) == 2
