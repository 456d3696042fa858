"""Talking to the car: control intents (stop, wait, go on, cancel), a bare negation that
contradicts the instruction in force, statuses that say what is in force and what the car
does next, and another language answered as such: the gate and the dialogue alone, then
over real DDS (the encoder node; and the composed graph, where "stop" stops the shipped
memory policy's car and "go on" drives it on)."""

from __future__ import annotations

import json
import math

import pytest
from sdv_interfaces.msg import InstructionIntent

from sdv_control.intent_hold import COMFORT_DECEL, IntentHold
from sdv_control.policy.runtime.runner import PolicyOutput
from sdv_language.dialogue import Dialogue
from sdv_language.understanding import ONLY_ENGLISH, understand


@pytest.fixture(scope="module")
def vocab():
    from sdv_language.classifier import DEFAULT_CHECKPOINT
    from sdv_language.encoder import load

    return load(DEFAULT_CHECKPOINT)[1]


@pytest.mark.parametrize(
    "text, intent",
    [
        ("stop", "stop"),
        ("please stop the car", "stop"),
        ("pull over", "stop"),
        ("ok, wait", "wait"),
        ("hold on", "wait"),
        ("go on", "resume"),
        ("continue please", "resume"),
        ("carry on", "resume"),
        ("keep going", "resume"),
        ("cancel that", "cancel"),
        ("forget it", "cancel"),
        ("never mind", "cancel"),
    ],
)
def test_control_intents_said_on_their_own(vocab, text, intent):
    u = understand(text, vocab)
    assert u.understood and u.intent == intent and not u.text


def test_intents_do_not_swallow_instructions(vocab):
    assert understand("keep going straight at the next junction", vocab).decisions == ["STRAIGHT"]
    assert understand("turn left, wait, no, right", vocab).decisions == ["RIGHT"]  # a correction, not a wait
    stop_at = understand("stop at the red house", vocab)
    assert not stop_at.understood and "say just 'stop'" in stop_at.reason
    assert not understand("go to the church and park", vocab).understood  # the wrong suite's words stay refused


def test_bare_negations_say_what_they_negate_and_an_alternative_is_followed(vocab):
    u = understand("don't turn left", vocab)
    assert not u.understood and u.negated == ["LEFT"]
    assert understand("not left, straight", vocab).decisions == ["STRAIGHT"]
    assert understand("do not go straight ahead at the light", vocab).negated == ["STRAIGHT"]


@pytest.mark.parametrize(
    "text",
    [
        "Biegen Sie an der nächsten Kreuzung links ab",
        "gira a la izquierda en el próximo cruce",
        "tournez à gauche au prochain carrefour",
    ],
)
def test_another_language_is_answered_as_such(vocab, text):
    assert understand(text, vocab).reason == ONLY_ENGLISH


def test_dialogue_says_what_is_in_force_and_what_happens_next():
    d = Dialogue()
    st = d.instruction("turn left at the next junction", ["LEFT"])
    assert st["in_force"] == "turn left at the next junction" and "I will turn left" in st["says"]
    st, msg = d.intent("stop")
    assert msg["intent"] == "stop" and msg["instruction"] == "turn left at the next junction" and d.held == "stop"
    assert "Stopping now" in st["says"] and "go on" in st["says"]
    st, msg = d.intent("resume")
    assert msg["intent"] == "resume" and d.held is None and st["says"].startswith("Going on with")
    # a negation of another way changes nothing, and says so
    st, msg = d.negation(["RIGHT"], "x")
    assert msg is None and st["in_force"] == "turn left at the next junction" and "stays in force" in st["says"]
    # a bare negation of the way in force cancels it: never silently in force
    st, msg = d.negation(["LEFT"], "x")
    assert msg["intent"] == "cancel" and msg["instruction"] == "turn left at the next junction"
    assert st["in_force"] is None and st["cancelled"] == "turn left at the next junction" and "which way" in st["says"]
    st = d.refusal("I don't know the word 'zorp'")
    assert not st["understood"] and "Nothing is in force" in st["says"]
    st, msg = d.intent("cancel")
    assert msg is None and "Nothing to cancel" in st["says"]
    assert d.intent("resume")[1] is None
    with pytest.raises(ValueError):
        d.intent("fly")


def test_the_hold_stops_comfortably_keeps_steering_and_waits_for_go_on():
    h = IntentHold()
    drive = PolicyOutput(0.1, 0.5, 0.0, target_speed=6.0)
    assert h.apply(drive, 5.0) is drive
    msg = lambda intent, seq, about="turn left": (intent, seq, about)  # noqa: E731
    assert h.on_intent(*msg("stop", 1), "turn left") == "hold"
    out = h.apply(drive, 5.0)
    assert out.steer == 0.1 and out.throttle == 0.0 and 0.2 < out.brake < 0.6 and out.target_speed == 0.0
    assert out.stopped.startswith("stop")
    assert h.apply(drive, 0.0).brake == 0.6  # held at a standstill
    assert h.apply(drive, 5.0, inside_junction=True).throttle == 0.5  # not across the junction box
    assert h.on_intent(*msg("stop", 1), "turn left") is None  # a repeat
    assert h.on_intent(*msg("resume", 2, "turn right"), "turn left") is None  # about another instruction: stale
    assert h.on_intent(*msg("fly", 3), "turn left") is None  # an intent no node knows
    assert h.on_intent(*msg("resume", 4), "turn left") == "release" and h.apply(drive, 5.0) is drive
    assert h.on_intent(*msg("wait", 5), "turn left") == "hold"
    h.new_instruction()
    assert h.held is None
    assert h.on_intent(*msg("cancel", 6), "turn left") == "cancel"
    assert COMFORT_DECEL < 4.0


def _status_of(ex, statuses, pred, timeout=10.0):
    from conftest import spin_until

    assert spin_until(ex, lambda: any(pred(s) for s in statuses), timeout=timeout), statuses[-3:]
    return next(s for s in statuses if pred(s))


def test_a_bare_negation_while_an_instruction_is_in_force_leaves_nothing_in_force(ros_context):
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from std_msgs.msg import String

    from sdv_base.ros_graph import INSTRUCTION, LATCHED, RELIABLE
    from sdv_language.encoder_node import InstructionEncoderNode

    ctx, _ = ros_context
    enc = InstructionEncoderNode(context=ctx)
    probe = Node("probe", context=ctx)
    statuses: list[dict] = []
    intents: list[dict] = []
    probe.create_subscription(String, "instruction/status", lambda m: statuses.append(json.loads(m.data)), RELIABLE)
    keep = lambda m: intents.append({"intent": m.intent, "seq": m.seq, "instruction": m.instruction or None})  # noqa: E731
    probe.create_subscription(InstructionIntent, "instruction/intent", keep, LATCHED)
    say = probe.create_publisher(String, "instruction/text", INSTRUCTION)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(enc)
    ex.add_node(probe)
    try:
        say.publish(String(data="don't turn left at the next junction"))  # nothing in force: refused
        st = _status_of(ex, statuses, lambda s: s.get("understood") is False)
        assert st["in_force"] is None and "Nothing is in force" in st["says"]
        say.publish(String(data="turn left at the next junction"))
        _status_of(ex, statuses, lambda s: s.get("in_force") == "turn left at the next junction")
        say.publish(String(data="don't turn left"))
        st = _status_of(ex, statuses, lambda s: s.get("intent") == "cancel")
        assert st["in_force"] is None and enc.current is None and "cancelled" in st["says"]
        from conftest import spin_until

        assert spin_until(ex, lambda: any(i["intent"] == "cancel" for i in intents), timeout=5.0)
        assert intents[-1]["instruction"] == "turn left at the next junction"
        # a new trip (the benchmark's next episode): the last trip's instruction is not in force
        say.publish(String(data="turn left at the next junction"))
        _status_of(ex, statuses, lambda s: s.get("in_force") == "turn left at the next junction" and s is statuses[-1])
        enc.new_trip()
        n = len(statuses)
        say.publish(String(data="don't turn left"))
        st = _status_of(ex, statuses, lambda s: s in statuses[n:])
        assert st["understood"] is False and st["in_force"] is None
        say.publish(String(data="Biegen Sie an der nächsten Kreuzung links ab"))
        st = _status_of(ex, statuses, lambda s: "English" in s.get("reason", ""))
        assert "'biegen'" not in st["says"]  # no list of its words as unknown
    finally:
        ex.shutdown()
        enc.destroy_node()
        probe.destroy_node()


@pytest.mark.timeout(300)
def test_stop_stops_the_car_in_the_composed_graph_and_go_on_drives_it_on(ros_context):
    from conftest import spin_until
    from nav_msgs.msg import Odometry
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter as P
    from std_msgs.msg import String

    from sdv_base.ros_graph import INSTRUCTION, RELIABLE
    from sdv_control.policy.runtime.policy_node import PolicyNode
    from sdv_language.encoder_node import InstructionEncoderNode
    from sdv_perception.segmenter_node import SegmenterNode
    from sdv_sim.sim_node import TownSimNode

    ctx, _ = ros_context
    sim = TownSimNode(context=ctx, parameter_overrides=[P("lockstep_timeout_s", value=5.0), P("npc_count", value=0)])
    nodes = [sim, SegmenterNode(context=ctx), InstructionEncoderNode(context=ctx), PolicyNode(context=ctx)]
    probe = Node("probe", context=ctx)
    speeds: list[float] = []
    probe.create_subscription(Odometry, "vehicle/odometry", lambda m: speeds.append(m.twist.twist.linear.x), RELIABLE)
    say = probe.create_publisher(String, "instruction/text", INSTRUCTION)
    ex = SingleThreadedExecutor(context=ctx)
    for n in [*nodes, probe]:
        ex.add_node(n)
    try:
        assert spin_until(ex, lambda: len(speeds) >= 5, timeout=60.0)
        say.publish(String(data="turn left at the next junction"))
        assert spin_until(ex, lambda: speeds[-1] > 3.0, timeout=60.0), max(speeds)
        say.publish(String(data="stop"))
        n0 = len(speeds)
        assert spin_until(ex, lambda: abs(speeds[-1]) < 0.05, timeout=60.0), speeds[-5:]
        frames = len(speeds) - n0
        decel = max(-(b - a) / 0.1 for a, b in zip(speeds[n0:], speeds[n0 + 1 :], strict=False))
        assert decel < 4.5 and frames > 5  # a comfortable stop, not an emergency brake
        n1 = len(speeds)
        assert spin_until(ex, lambda: len(speeds) > n1 + 40, timeout=30.0)  # 4 s of frames: it holds
        assert max(abs(v) for v in speeds[n1:]) < 0.1
        say.publish(String(data="go on"))
        assert spin_until(ex, lambda: speeds[-1] > 2.0, timeout=60.0), speeds[-5:]
        assert not math.isnan(speeds[-1])
    finally:
        ex.shutdown()
        for n in [*nodes, probe]:
            n.destroy_node()


def test_the_hand_written_held_out_set_is_well_formed_and_scored():
    """test/data/natural_instructions.tsv (issue 32): at least 300 instructions, at least 25
    in each of the eleven categories, every expected plan in the set's notation; the scorer
    reads every row (its figures are reported in docs/language.md, never tuned on)."""
    from collections import Counter

    from sdv_language.natural_eval import CATEGORIES, read_rows, score

    rows = read_rows()
    per = Counter(r.category for r in rows)
    assert len(rows) >= 300 and set(per) == set(CATEGORIES) and min(per.values()) >= 25
    assert len({r.text for r in rows}) == len(rows)
    from sdv_language.classifier import DEFAULT_CHECKPOINT
    from sdv_language.encoder import load

    res = score(rows, load(DEFAULT_CHECKPOINT)[1])
    assert res["all"]["n"] == len(rows)
    assert sum(c["n"] for c in res["categories"].values()) == len(rows)
    c = res["all"]
    assert c.get("handled", 0) + c.get("refused", 0) + c.get("misread", 0) == c["n"]


def test_language_bench_prints_its_figures(tmp_path, capsys):
    from sdv_language.language_bench import main

    assert main(["--instructions", "10", "--json", str(tmp_path / "l.json")]) == 0
    out = json.loads((tmp_path / "l.json").read_text())
    assert out["natural"]["n"] >= 300 and out["generated"]["n"] == 10
    assert 0 < out["natural"]["p50_ms"] <= out["natural"]["p95_ms"] <= out["natural"]["max_ms"]
