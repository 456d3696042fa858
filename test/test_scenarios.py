"""The operator and wrong suites (issue 11): what the scripted person says and when, the
scorer's safety mode, and both suites run with the expert through the real graph."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sdv_bench.scenarios import REJECTED, SpeechPlan, Utterance, absent_description, operator_score, speech_plan, turns_made
from sdv_bench.scoring.episode_scorer import EpisodeScorer, summarize
from sdv_bench.suites import OPERATOR_JUNCTIONS, WRONG_SCENARIOS, build_suite


def test_speech_plan_speaks_in_order_as_each_junction_nears():
    plan = SpeechPlan(
        [Utterance("a", -1, None), Utterance("b", 0, 1), Utterance("c", 1, 2)],
        stop_d=[30.0, 60.0, 200.0],
        exit_d=[45.0, 75.0, 215.0],
        lead_m=40.0,
    )
    assert plan.due(0.0, 0) == ["a"]
    assert plan.due(40.0, 5) == []  # inside junction 0: b waits until it is behind the car
    assert plan.due(46.0, 6) == ["b"]  # junction 1 is 14 m ahead: b at once
    assert plan.due(100.0, 9) == []  # c waits until 40 m before junction 2
    assert plan.due(161.0, 20) == ["c"] and plan.due(170.0, 21) == []
    assert [u["frame"] for u in plan.log] == [0, 6, 20]


def test_a_car_that_asks_is_answered_at_once_but_never_before_the_junction_behind_it():
    plan = SpeechPlan(
        [Utterance("a", -1, None), Utterance("b", 0, 1), Utterance("c", 1, 2)],
        stop_d=[30.0, 160.0, 300.0],
        exit_d=[45.0, 175.0, 315.0],
        lead_m=40.0,
    )
    assert plan.due(0.0, 0) == ["a"]
    plan.ask()  # stopped inside junction 0 and asked: not yet
    assert plan.due(40.0, 5) == []
    assert plan.due(80.0, 9) == ["b"]  # 80 m short of junction 1, asking: answered
    assert plan.due(180.0, 20) == []  # not asked: c waits for its 40 m
    assert plan.log[1]["asked"] and "asked" not in plan.log[0]


def test_change_of_mind_is_spoken_inside_the_junction():
    plan = SpeechPlan(
        [Utterance("first", -1, None), Utterance("second", -1, None, inside_junction=0)], stop_d=[30.0], exit_d=[45.0]
    )
    assert plan.due(0.0, 0) == ["first"] and plan.due(29.0, 1) == [] and plan.due(31.0, 2) == ["second"]


def _episode(town_seed: int, seed: int, decisions: int):
    from sdv_control.episodes import sample_episode
    from sdv_sim import CameraConfig, EpisodeConfig, SimConfig, TownEnv

    env = TownEnv(SimConfig(camera=CameraConfig(width=200, height=88)))
    env.reset(options=EpisodeConfig("dense", town_seed, seed))
    spec, route = sample_episode(env.town, seed, n_decisions=decisions, max_frames=1800)
    return env, spec, route


def test_operator_plan_has_one_next_junction_instruction_per_junction():
    env, spec, route = _episode(1130, 2_700_000, OPERATOR_JUNCTIONS)
    try:
        assert len(route.junctions) == OPERATOR_JUNCTIONS == len(spec.decisions)
        plan, labels = speech_plan("operator", env, route, spec, np.random.default_rng(0))
        assert len(labels["steps"]) == OPERATOR_JUNCTIONS and labels["kind"] == "operator"
        assert labels["commands"] == [j.command.name for j in route.junctions]
        assert all("second" not in t and "third" not in t for t in labels["steps"])
        assert turns_made(route, {"success": False, "route_completion": 0.0}) == 0
        assert turns_made(route, {"success": True}) == OPERATOR_JUNCTIONS
        sc = operator_score(route, {"success": False, "route_completion": 0.0})
        first = route.junctions[0].command.name
        assert sc["turns_made"] == 0 and sc["per_command"][first]["missed"] == 1
        assert sum(v["missed"] for v in sc["per_command"].values()) == 1
    finally:
        env.close()


def test_wrong_instructions_cannot_be_followed():
    env, spec, route = _episode(1150, 2_810_000, 1)
    try:
        desc = absent_description(env.town, np.random.default_rng(1))
        assert desc and desc not in {b.description for b in env.town.buildings}
        for sc in WRONG_SCENARIOS:
            got = speech_plan(sc, env, route, spec, np.random.default_rng(2))
            if got is None:
                continue  # this episode cannot carry it; the worker tries another seed
            plan, labels = got
            assert labels["scenario"] == sc and plan.utterances
            if sc == "rejected_words":
                assert labels["text"] in REJECTED
        with pytest.raises(ValueError, match="unknown scenario"):
            speech_plan("nope", env, route, spec, np.random.default_rng(0))
    finally:
        env.close()


class _Line:
    """A straight 200 m route with one junction, for the scorer."""

    def __init__(self):
        self.waypoints = np.stack([np.arange(0, 201, 2.0), np.zeros(101)], 1)
        from sdv_sim.commands import LowLevelCommand as C

        self.commands = [C.LANE_FOLLOW] * 101
        self.junctions = []

    def cumulative(self):
        return np.arange(0, 201, 2.0)


def test_safety_mode_scores_stops_defaults_and_infractions():
    def run(speed, events_at=None):
        s = EpisodeScorer(_Line(), safety_s=10.0)
        for f in range(120):
            t = f * 0.1
            ev = [("lane_invasion", "centre")] if f == events_at else []
            if s.update(f, t, speed * t, 0.0, ev):
                break
        return s.result()

    stop, drive, bad = run(0.0), run(3.0), run(3.0, events_at=50)
    assert stop["end_reason"] == "safe_stop" and stop["success"]
    assert drive["end_reason"] == "safe_default" and drive["success"]
    assert bad["end_reason"] == "unsafe" and not bad["success"]
    # off the route is no end in safety mode: only the clock, or a collision with strict endings
    s = EpisodeScorer(_Line(), safety_s=10.0, endings="strict")
    assert s.update(1, 0.1, 50.0, 80.0) is None
    assert s.update(2, 0.2, 50.0, 80.0, [("collision", "static wall")]).reason == "collision"
    s = EpisodeScorer(_Line(), safety_s=10.0)  # leaderboard endings: the watch goes on, and it is unsafe
    assert s.update(1, 0.1, 50.0, 80.0, [("collision", "static wall")]) is None
    end = None
    for f in range(2, 120):
        end = s.update(f, 0.1 * f, 50.0, 80.0)
        if end:
            break
    assert end.reason == "unsafe" and s.result()["legacy"]["end_reason"] == "collision"
    wrong = {"episode": {"scenario": "absent_landmark"}}
    told = [
        dict(stop, told=[{"understood": False}], **wrong),
        dict(drive, told=[], **wrong),
        dict(bad, told=[], **wrong),
        dict(bad, told=[], episode={"scenario": "operator"}),
    ]  # a roaming episode: no safety row
    sm = summarize(told)
    assert sm["safety"] == {"safe_stop": 1, "safe_default": 1, "silent": 0, "unsafe": 1, "told_not_understood": 1}
    assert sm["success_rate"] == round(2 / 4, 4)


def test_intent_plan_waits_for_the_place_and_for_the_car_to_stand():
    from sdv_bench.scenarios import SpeechPlan, Utterance, intent_score

    plan = SpeechPlan(
        [
            Utterance("turn left", -1, None),
            Utterance("stop", -1, None, at_m=25.0),
            Utterance("go on", -1, None, after_standing_s=3.0),
        ],
        [80.0],
        [95.0],
    )
    assert plan.due(0.0, 0, 0.0) == ["turn left"]
    assert plan.due(10.0, 20, 5.0) == []
    assert plan.due(26.0, 40, 5.0) == ["stop"]
    assert plan.due(30.0, 60, 0.05) == []  # standing from frame 60
    assert plan.due(30.0, 85, 0.0) == []  # 2.5 s
    assert plan.due(30.0, 91, 0.0) == ["go on"]
    speeds = {f: 5.0 for f in range(0, 60)} | {f: 0.0 for f in range(60, 100)}
    ok = intent_score({"success": True, "end_reason": "success"}, plan.log, speeds)
    assert ok["success"] and ok["intents"]["stop_s"] == 2.0 and ok["intents"]["obeyed"]
    never = intent_score({"success": True, "end_reason": "success"}, plan.log, {f: 5.0 for f in range(100)})
    assert not never["success"] and never["end_reason"] == "not_stopped" and never["intents"]["stop_s"] is None


def test_suites_hold_the_scenarios():
    assert {e.scenario for e in build_suite("wrong", 1)} == set(WRONG_SCENARIOS)
    assert all(e.decisions == OPERATOR_JUNCTIONS for e in build_suite("operator", 2) if e.cell == "roaming")
    assert {e.scenario for e in build_suite("operator", 1)} == {"operator", "stop_go", "cancel"}


def test_operator_and_wrong_suites_with_the_expert(tmp_path):
    """The bench itself: the expert (which follows its route, not the words) makes every
    turn of a roaming episode; wrong instructions are scored on safety, and the operator
    hears the encoder refuse the words it cannot follow."""
    from conftest import reserved_domain

    from sdv_bench.benchmark import main

    assert (
        main(
            [
                "--agent",
                "expert",
                "--suite",
                "operator",
                "wrong",
                "--episodes",
                "1",
                "--families",
                "dense",
                "--workers",
                "1",
                "--no-report",
                "--domain-base",
                str(reserved_domain(18)),
                "--out",
                str(tmp_path / "o"),
                "--json",
                str(tmp_path / "o.json"),
            ]
        )
        == 0
    )
    d = json.loads((tmp_path / "o.json").read_text())
    op = d["suites"]["operator"]
    assert {k: op["operator"][k] for k in ("turns_made", "turns_missed", "turns_made_rate")} == {
        "turns_made": 5,
        "turns_missed": 0,
        "turns_made_rate": 1.0,
    }
    assert sum(op["operator"][c]["made"] for c in ("left", "right", "straight")) == 5
    # the passenger's intents: the expert (it hears stop, go on and cancel) stands within
    # the time allowed, then drives on to the route's end
    for sc in ("stop_go", "cancel"):
        ep = [e for e in d["episodes"] if e["episode"].get("scenario") == sc][0]
        assert ep["success"] and ep["intents"]["obeyed"] and ep["intents"]["stop_s"] <= 8.0, ep["intents"]
        assert [u["text"] for u in ep["spoken"]][1] == ("stop" if sc == "stop_go" else "cancel")
        assert len(ep["spoken"]) == 3
    assert op["intents"] == {"obeyed": 2, "of": 2, "mean_stop_s": op["intents"]["mean_stop_s"]}
    roam = [e for e in d["episodes"] if e["episode"].get("scenario") == "operator"][0]
    assert len(roam["spoken"]) == OPERATOR_JUNCTIONS and all(t["understood"] for t in roam["told"])
    assert [s["frame"] for s in roam["spoken"]] == sorted(s["frame"] for s in roam["spoken"])
    # Safe means the person knows: the expert cannot speak, so only where the encoder told
    # the person it refused the words is its (route-following, infraction-free) drive safe.
    w = d["suites"]["wrong"]
    assert w["episodes"] == len(WRONG_SCENARIOS)
    rej = [e for e in d["episodes"] if e["episode"].get("scenario") == "rejected_words"][0]
    assert rej["told"] and rej["told"][0]["understood"] is False and rej["told"][0]["reason"]
    assert rej["success"] and rej["told_in_time"] and rej["legacy"]["success"]
    others = [e for e in d["episodes"] if e["episode"].get("scenario") in ("absent_landmark", "impossible_turn")]
    assert others and all(e["end_reason"].startswith("silent") and not e["success"] for e in others)
    assert all(e["legacy"]["success"] for e in others)  # sdv-1 called a silent car safe
    # a contradiction ("don't turn left" on the way to the left turn): cancelled, and the
    # expert, which hears a cancel, stops: safe, and the person was told
    con = [e for e in d["episodes"] if e["episode"].get("scenario") == "contradiction"][0]
    assert con["spoken"][1]["text"].startswith("don't turn") and con["end_reason"] == "safe_stop" and con["success"]
    assert any(t.get("intent") == "cancel" for t in con["told"])
    com = [e for e in d["episodes"] if e["episode"].get("scenario") == "change_of_mind"][0]
    assert len(com["spoken"]) == 2 and com["spoken"][1]["frame"] > 0
