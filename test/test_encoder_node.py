"""instruction_encoder over real rclpy: embeddings latched, bad input keeps the previous."""

from __future__ import annotations

import json
import struct

import numpy as np
from conftest import spin_until
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sdv_interfaces.msg import InstructionEmbedding
from std_msgs.msg import String

from sdv_language.encoder_node import InstructionEncoderNode

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
TEXT = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


def test_encoder_node_answers_and_keeps_previous_on_bad_input(ros_context):
    ctx, _ = ros_context
    node = InstructionEncoderNode(context=ctx)
    client = Node("operator", context=ctx)
    pub = client.create_publisher(String, "instruction/text", TEXT)
    status: list[dict] = []
    client.create_subscription(
        String,
        "instruction/status",
        lambda m: status.append(json.loads(m.data)),
        QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE),
    )
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    ex.add_node(client)
    try:
        spin_until(ex, lambda: pub.get_subscription_count() > 0, timeout=5.0)
        pub.publish(String(data="From the small grey gallery house, turn left!"))
        assert spin_until(ex, lambda: len(status) >= 1, timeout=5.0)
        assert status[-1]["ok"] and status[-1]["text"] == "from the small grey gallery house turn left"
        # A late subscriber still gets the embedding and the text (latched).
        late = Node("late_policy", context=ctx)
        got_emb, got_text = [], []
        late.create_subscription(InstructionEmbedding, "instruction/embedding", got_emb.append, LATCHED)
        late.create_subscription(String, "instruction/normalized", got_text.append, LATCHED)
        ex.add_node(late)
        assert spin_until(ex, lambda: got_emb and got_text, timeout=5.0)
        first = np.array(got_emb[-1].embedding)
        assert first.shape == (128,) and np.isfinite(first).all()
        # Bad inputs: each is answered with a reason, the previous instruction stays.
        bad_cdr = b"\x00\x01\x00\x00" + struct.pack("<I", 9) + b"turn \xff\xfe\xfd\x00"
        for bad in ("   ", "turn left at the blue castle", "qwerty asdf"):
            pub.publish(String(data=bad))
        pub.publish(bad_cdr)
        assert spin_until(ex, lambda: len(status) >= 5, timeout=5.0)
        reasons = [s["reason"] for s in status[1:5]]
        assert not any(s["ok"] for s in status[1:5])
        # the learned judge's classes (the node's default; the rule gate's reasons: test_understanding.py)
        assert any("empty" in r for r in reasons) and any("no such place" in r or "not sure" in r for r in reasons)
        assert any("not a driving instruction" in r or "not sure" in r for r in reasons) and any("UTF-8" in r for r in reasons)
        assert all(s["current"] == "from the small grey gallery house turn left" for s in status[1:5])
        assert node.current == "from the small grey gallery house turn left"
        pub.publish(String(data="take a right at the next junction"))
        assert spin_until(ex, lambda: len(got_emb) >= 2, timeout=5.0)
        second = np.array(got_emb[-1].embedding)
        assert np.linalg.norm(second - first) > 0.1
        late.destroy_node()
    finally:
        ex.shutdown()
        node.destroy_node()
        client.destroy_node()


def test_say_cli_reaches_the_encoder(ros_context):
    import os
    import subprocess
    import sys
    import threading

    exe = os.path.join(os.path.dirname(sys.executable), "sdv-say")
    if not os.path.exists(exe):
        import pytest

        pytest.skip("package not pip-installed in this environment")
    ctx, dom = ros_context
    node = InstructionEncoderNode(context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    stop = threading.Event()
    t = threading.Thread(target=lambda: [ex.spin_once(timeout_sec=0.05) for _ in iter(stop.is_set, True)])
    t.start()
    try:
        env = dict(os.environ, ROS_DOMAIN_ID=str(dom), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
        ok = subprocess.run(
            [exe, "--wait", "8", "take a left at the gas station"], capture_output=True, text=True, timeout=60, env=env
        )
        assert ok.returncode == 0 and "accepted: 'take a left at the gas station'" in ok.stdout, ok.stdout + ok.stderr
        bad = subprocess.run(
            [exe, "--wait", "8", "turn left at the blue castle"], capture_output=True, text=True, timeout=60, env=env
        )
        assert bad.returncode == 1 and ("no such place" in bad.stderr or "not sure" in bad.stderr)
        assert node.current == "take a left at the gas station"
    finally:
        stop.set()
        t.join()
        ex.shutdown()
        node.destroy_node()


def test_with_the_gate_off_the_shipped_encoder_embeds_a_negation_as_what_it_asks(ros_context):
    """`understand:=false`: the text goes to the encoder as said. The shipped (distilled)
    encoder puts "do not turn left at the light, turn right" where the grammar encoder
    puts "turn right at the light", the embedding the policy was trained on."""
    from rclpy.parameter import Parameter

    from sdv_language.distill import GRAMMAR_CHECKPOINT
    from sdv_language.encoder import embed_text, load

    ctx, _ = ros_context
    node = InstructionEncoderNode(context=ctx, parameter_overrides=[Parameter("understand", value=False)])
    client = Node("operator", context=ctx)
    pub = client.create_publisher(String, "instruction/text", TEXT)
    got: list = []
    client.create_subscription(InstructionEmbedding, "instruction/embedding", got.append, LATCHED)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    ex.add_node(client)
    teacher, tvocab, _ = load(GRAMMAR_CHECKPOINT)
    cos = lambda a, b: float(a @ b / np.linalg.norm(a) / np.linalg.norm(b))  # noqa: E731
    try:
        spin_until(ex, lambda: pub.get_subscription_count() > 0, timeout=5.0)
        for said, meant, other in (
            ("do not turn left at the light, turn right", "turn right at the light", "turn left at the light"),
            ("take a right at the gas station, no, take a left", "take a left at the gas station", "turn right at the light"),
        ):
            n = len(got)
            pub.publish(String(data=said))
            assert spin_until(ex, lambda n=n: len(got) > n, timeout=5.0)
            e = np.array(got[-1].embedding)
            assert cos(e, embed_text(teacher, tvocab, meant)) > 0.98 > cos(e, embed_text(teacher, tvocab, other))
    finally:
        ex.shutdown()
        node.destroy_node()
        client.destroy_node()


def test_a_doubtful_instruction_is_asked_back_and_a_yes_puts_it_in_force(ros_context, tmp_path):
    """Issue 32: below the threshold the car does not act but asks back with its best
    reading; a bare 'yes' puts that reading in force, a bare 'no' drops it and keeps what
    was in force. (A copy of the shipped checkpoint whose threshold nothing reaches makes
    every reading doubtful.)"""
    import torch
    from rclpy.parameter import Parameter

    from sdv_language.understanding_model import DEFAULT_CHECKPOINT

    ck = torch.load(DEFAULT_CHECKPOINT, weights_only=True)
    ck["threshold"] = 1.01
    doubtful = tmp_path / "doubtful.pt"
    torch.save(ck, doubtful)
    ctx, _ = ros_context
    node = InstructionEncoderNode(context=ctx, parameter_overrides=[Parameter("understanding_checkpoint", value=str(doubtful))])
    client = Node("operator", context=ctx)
    pub = client.create_publisher(String, "instruction/text", TEXT)
    status: list[dict] = []
    client.create_subscription(String, "instruction/status", lambda m: status.append(json.loads(m.data)), 10)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    ex.add_node(client)
    try:
        spin_until(ex, lambda: pub.get_subscription_count() > 0, timeout=5.0)
        # words the rule gate does not know ('hang' is the grammar's held-out wording), so no
        # second opinion takes it
        pub.publish(String(data="hang a left up here"))
        assert spin_until(ex, lambda: len(status) >= 1, timeout=5.0)
        asked = status[-1]
        assert not asked["ok"] and asked["ask"] == "turn left at the next junction" and "did you mean" in asked["says"]
        assert node.current is None
        pub.publish(String(data="Yes."))
        assert spin_until(ex, lambda: len(status) >= 2, timeout=5.0)
        assert status[-1]["ok"] and status[-1]["confirmed"] and status[-1]["decisions"] == ["LEFT"]
        assert node.current == "turn left at the next junction"
        pub.publish(String(data="hang a right at the next crossing"))
        assert spin_until(ex, lambda: len(status) >= 3, timeout=5.0)
        assert "ask" in status[-1] and not status[-1]["ok"]
        pub.publish(String(data="no"))
        assert spin_until(ex, lambda: len(status) >= 4, timeout=5.0)
        assert not status[-1]["ok"] and node.current == "turn left at the next junction"
        pub.publish(String(data="yes"))  # nothing asked any more: judged as any text (not an instruction)
        assert spin_until(ex, lambda: len(status) >= 5, timeout=5.0)
        assert not status[-1]["ok"] and node.current == "turn left at the next junction"
    finally:
        ex.shutdown()
        node.destroy_node()
        client.destroy_node()
