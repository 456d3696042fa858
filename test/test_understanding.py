"""The understanding gate in front of the encoder: every instruction the grammar can
generate is understood with its decisions in order, near misspellings and fillers are
repaired, and each class of instruction it cannot follow gets its reason."""

from __future__ import annotations

import pytest

from sdv_language.text_dataset import sample_instructions
from sdv_language.tokenizer import Vocabulary
from sdv_language.understanding import understand

VOCAB = Vocabulary.from_grammar()


def test_every_generated_instruction_is_understood_with_its_decisions():
    for ins in sample_instructions(1500, "train", 7, two_step=0.3):
        u = understand(ins.text, VOCAB)
        assert u.understood, (ins.text, u.reason)
        assert u.decisions == [c.name for c in ins.commands], ins.text


def test_the_rule_gate_does_not_know_the_held_out_wording_and_never_misreads_it():
    """Issue 32: nothing hand-written knows the phrasing suite's held-out words, so the rule
    gate refuses a held-out instruction that needs them (the learned judge is tested on them
    in test_learned_understanding.py); what it does take, it takes with the meant decisions."""
    refused = 0
    for ins in sample_instructions(800, "heldout", 7, two_step=0.3):
        u = understand(ins.text, VOCAB)
        if not u.understood:
            refused += 1
            continue
        assert u.decisions == [c.name for c in ins.commands], ins.text
    assert refused > 100


@pytest.mark.parametrize(
    "text, want, decisions",
    [
        ("Please, turn rigth at the small grey gallery house!", "turn right at the small grey gallery house", ["RIGHT"]),
        ("turn lfet at the next junction", "turn left at the next junction", ["LEFT"]),
        ("um, take the second right", "take the second right", ["RIGHT"]),
        ("Let's take a left at the big red house", "take a left at the big red house", ["LEFT"]),
        ("turn left, no, right", "turn right", ["RIGHT"]),
        ("turn left, sorry, turn right at the light", "turn right at the light", ["RIGHT"]),
        (
            "take a left from the light, then head straight",
            "take a left from the light then head straight",
            ["LEFT", "STRAIGHT"],
        ),
        ("TURN LEFT AT THE NEXT INTERSECTION", "turn left at the next intersection", ["LEFT"]),
        # a negation with what to do instead: the negated clause dropped, its place kept
        ("don't turn left at the light, turn right", "turn right at the light", ["RIGHT"]),
        ("turn right at the light, not left", "turn right at the light", ["RIGHT"]),
        ("never head straight from the gas station, make a left", "make a left from the gas station", ["LEFT"]),
        # a corrected action with no place of its own takes the corrected one's
        (
            "take a left at the small red garage, no, keep going straight",
            "keep going straight at the small red garage",
            ["STRAIGHT"],
        ),
        ("turn left at the light, i mean head straight", "head straight at the light", ["STRAIGHT"]),
    ],
)
def test_repaired_instructions(text, want, decisions):
    u = understand(text, VOCAB)
    assert u.understood and u.text == want and u.decisions == decisions, u


@pytest.mark.parametrize(
    "text, reason",
    [
        ("don't turn left at the light", "not where not to"),
        ("never take the second right", "not where not to"),
        ("avoid the light, turn left", "not where not to"),
        ("turn left, not left", "both to go left and not to"),
        ("don't go straight, turn left, take the second right", "more than one way"),
        ("make a u-turn", "'u-turn' is not something I can do"),
        ("turn around at the next junction", "'turning around' is not something I can do"),
        ("turn left at the church", "I don't know the landmark 'church'"),
        ("go left or right at the junction", "was that left or right?"),
        ("turn left, no wait", "which way should I go?"),
        ("the", "I don't hear a direction"),
        ("at", "I don't hear a direction"),
        ("qwerty asdf turn", "I don't know the words 'qwerty', 'asdf'"),
        ("   ", "empty"),
        (b"turn \xff left", "UTF-8"),
    ],
)
@pytest.mark.parametrize("vocabulary", ["grammar", "shipped"])
def test_not_understood_with_a_reason(text, reason, vocabulary):
    """With the shipped (widened) vocabulary too: its fillers once made 'or' look like one
    ('go left or right' became LEFT then RIGHT)."""
    from sdv_language.distill import student_vocab

    u = understand(text, VOCAB if vocabulary == "grammar" else student_vocab(VOCAB))
    assert not u.understood and reason in u.reason, u
    assert u.status() == {"ok": False, "understood": False, "reason": u.reason}


def test_the_encoder_node_keeps_the_previous_instruction_for_each_class(ros_context):
    import json

    from conftest import spin_until
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    from sdv_language.encoder_node import InstructionEncoderNode

    ctx, _ = ros_context
    from rclpy.parameter import Parameter

    # the rule gate's reasons (the learned judge's: test_learned_understanding.py)
    node = InstructionEncoderNode(context=ctx, parameter_overrides=[Parameter("understanding", value="rules")])
    client = Node("operator", context=ctx)
    pub = client.create_publisher(
        String,
        "instruction/text",
        QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL),
    )
    status: list[dict] = []
    client.create_subscription(
        String,
        "instruction/status",
        lambda m: status.append(json.loads(m.data)),
        QoSProfile(depth=20, reliability=ReliabilityPolicy.RELIABLE),
    )
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    ex.add_node(client)
    try:
        spin_until(ex, lambda: pub.get_subscription_count() > 0, timeout=5.0)
        pub.publish(String(data="turn left at the next junction, then take a right"))
        assert spin_until(ex, lambda: len(status) >= 1, timeout=5.0)
        assert status[0]["understood"] and status[0]["decisions"] == ["LEFT", "RIGHT"]
        bad = {
            # (a bare negation of a way in force cancels it instead: test_intents.py)
            "turn left, not left": "both to go left and not to",
            "make a u-turn": "u-turn",
            "turn left at the church": "church",
            "left or right": "left or right?",
            "hmm": "direction",
        }
        for text in bad:
            pub.publish(String(data=text))
        assert spin_until(ex, lambda: len(status) >= 1 + len(bad), timeout=5.0)
        for st, want in zip(status[1:], bad.values(), strict=False):
            assert not st["understood"] and want in st["reason"]
            assert st["current"] == "turn left at the next junction then take a right"
        pub.publish(String(data="turn rigth at the light"))
        assert spin_until(ex, lambda: len(status) >= 2 + len(bad), timeout=5.0)
        assert status[-1]["corrected"] == {"rigth": "right"} and node.current == "turn right at the light"
    finally:
        ex.shutdown()
        node.destroy_node()
        client.destroy_node()


def test_a_new_instruction_acts_from_the_next_frame():
    """Through the composed graph (sim, segmenter, encoder, shipped policy): after a new
    instruction is published, at most the frame already in flight is answered with the old one."""
    from conftest import reserved_domain

    from sdv_bench.instruction_latency import measure

    res = measure(trials=3, domain_id=reserved_domain(7))
    assert res["frames_max"] <= 1, res


@pytest.mark.parametrize(
    "text, ignored, decisions",
    [
        ("cheers, take the second right", {"cheers": "thanks"}, ["RIGHT"]),
        ("turn left at the next junction, friend", {"friend": "buddy"}, ["LEFT"]),
    ],
)
@pytest.mark.parametrize("vocabulary", ["grammar", "shipped"])
def test_an_unseen_word_like_a_filler_is_dropped_and_said(text, ignored, decisions, vocabulary):
    """Also with the shipped (widened) vocabulary, which has 'thanks' and 'please' as words:
    a filler stays a filler (with the widened vocabulary this had halved the unseen fillers
    understood, 0.388 -> 0.208, until the filler table kept its fillers)."""
    from sdv_language.distill import student_vocab

    u = understand(text, VOCAB if vocabulary == "grammar" else student_vocab(VOCAB))
    assert u.understood and u.ignored == ignored and u.decisions == decisions and u.status()["ignored"] == ignored


@pytest.mark.parametrize(
    "text, word",
    [("steer left at the junction", "steer"), ("veer right at the light", "veer"), ("turn lift at the light", "lift")],
)
def test_a_real_word_is_not_taken_for_a_misspelling_of_another(text, word):
    u = understand(text, VOCAB)  # 'steer' once became 'see', 'lift' is a word, not a typo of 'left'
    assert not u.understood and repr(word) in u.reason


def test_held_out_words_never_seen_are_understood_or_refused_never_misread():
    from sdv_language.oov_eval import evaluate

    res = evaluate(n=80, seed=3)
    assert all(r["wrong"] == 0 for r in res.values()), {k: r["examples"]["wrong"] for k, r in res.items()}
    assert res["misspelt"]["right_rate"] >= 0.9 and res["filler"]["right_rate"] > 0.2
    assert res["landmark"]["right_rate"] == 1.0 and res["impossible"]["right_rate"] == 1.0


@pytest.mark.parametrize("split", ["train", "heldout"])
def test_every_widened_instruction_is_understood_with_its_decisions(split):
    """Polite, filler, synonym, template, negation and correction, training and held-out
    variants (sdv_language.widening), read with the widened encoder's vocabulary; those
    built on the grammar's held-out wording may be refused, never misread."""
    from sdv_language.distill import student_vocab
    from sdv_language.grammar import heldout_only_words
    from sdv_language.widening import sample_widened

    vocab = student_vocab(VOCAB)
    held = heldout_only_words()
    for w in sample_widened(1400, split, 11):
        u = understand(w.text, vocab)
        if not u.understood and set(w.text.replace(",", " ").split()) & held:
            continue
        assert u.understood, (w.text, u.reason)
        assert u.decisions == [c.name for c in w.commands], (w.text, u.text)
