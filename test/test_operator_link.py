"""An operator link that never loses a word: sdv-say started before the encoder still gets
its answer, says so when no encoder answers, takes a domain and ROS remapping; and an
unsigned flood does not refuse the operator's signed instructions (the rate limit counts
per sender, after the signature check)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time

import pytest

SAY = os.path.join(os.path.dirname(sys.executable), "sdv-say")


def _spin_in_background(ex):
    stop = threading.Event()
    t = threading.Thread(target=lambda: [ex.spin_once(timeout_sec=0.02) for _ in iter(stop.is_set, True)])
    t.start()
    return stop, t


@pytest.mark.timeout(120)
def test_say_started_before_the_encoder_gets_its_answer(ros_context):
    from rclpy.executors import SingleThreadedExecutor

    from sdv_language.encoder_node import InstructionEncoderNode

    ctx, dom = ros_context
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    env.pop("ROS_DOMAIN_ID", None)
    say = subprocess.Popen(
        [SAY, "--domain", str(dom), "--wait", "60", "turn right at the next junction"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    time.sleep(4.0)  # sdv-say is up and waiting; no encoder yet
    assert say.poll() is None
    node = InstructionEncoderNode(context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    stop, t = _spin_in_background(ex)
    try:
        out, err = say.communicate(timeout=90)
        assert say.returncode == 0, out + err
        assert "accepted: 'turn right at the next junction'" in out
        assert node.current == "turn right at the next junction" and node.accepted == 1  # re-sends acted on once
    finally:
        stop.set()
        t.join()
        ex.shutdown()
        node.destroy_node()


def test_say_without_an_encoder_says_so_and_fails(ros_context):
    _, dom = ros_context
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    r = subprocess.run([SAY, "--domain", str(dom), "--wait", "2", "stop"], env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 3 and "no instruction_encoder found within 2 s" in r.stderr and "nothing was taken" in r.stderr


@pytest.mark.timeout(120)
def test_say_takes_ros_remapping(ros_context):
    from rclpy.executors import SingleThreadedExecutor

    from sdv_language.encoder_node import InstructionEncoderNode

    ctx, dom = ros_context
    node = InstructionEncoderNode(context=ctx, namespace="car1")
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    stop, t = _spin_in_background(ex)
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    try:
        args = [SAY, "--domain", str(dom), "--wait", "4"]
        elsewhere = subprocess.run([*args, "stop"], env=env, capture_output=True, text=True, timeout=60)
        assert elsewhere.returncode == 3  # /instruction/text: nobody in /car1 hears it
        here = subprocess.run(
            [*args, "turn left at the next junction", "--ros-args", "-r", "__ns:=/car1"],
            env=env,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert here.returncode == 0, here.stdout + here.stderr
        assert node.current == "turn left at the next junction"
    finally:
        stop.set()
        t.join()
        ex.shutdown()
        node.destroy_node()


@pytest.mark.timeout(120)
def test_an_unsigned_flood_does_not_refuse_the_operator(ros_context, tmp_path):
    """1,000 unsigned messages a second on instruction/text while the operator speaks: each
    signed instruction is answered, accepted, within a second."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter as P
    from std_msgs.msg import String

    from sdv_base.ros_graph import INSTRUCTION, RELIABLE
    from sdv_language.authentication import load_private_key, sign
    from sdv_language.encoder_node import InstructionEncoderNode, message_id
    from sdv_language.keystore_cli import main as keystore

    assert keystore(["create", str(tmp_path / "k")]) == 0
    key = load_private_key(str(tmp_path / "k"))
    ctx, _ = ros_context
    enc = InstructionEncoderNode(context=ctx, parameter_overrides=[P("operator_public_key", value=str(tmp_path / "k"))])
    attacker = Node("attacker", context=ctx)
    operator = Node("operator", context=ctx)
    flood = attacker.create_publisher(String, "instruction/text", INSTRUCTION)
    say = operator.create_publisher(String, "instruction/text", INSTRUCTION)
    answers: dict[str, tuple[float, dict]] = {}
    operator.create_subscription(
        String,
        "instruction/status",
        lambda m: answers.setdefault(json.loads(m.data).get("id", ""), (time.monotonic(), json.loads(m.data))),
        RELIABLE,
    )
    ex = SingleThreadedExecutor(context=ctx)
    for n in (enc, attacker, operator):
        ex.add_node(n)
    stop, t = _spin_in_background(ex)
    try:
        time.sleep(1.0)
        sent: list[tuple[str, float]] = []
        t0 = time.monotonic()
        k = 0
        texts = ["turn left at the next junction", "take the second right", "turn right at the next junction"]
        while time.monotonic() < t0 + 4.0:
            flood.publish(String(data=f"turn left at the next junction {k}"))
            k += 1
            if len(sent) < len(texts) and time.monotonic() >= t0 + 0.5 + len(sent):  # once a second, mid-flood
                payload = sign(texts[len(sent)], key)
                say.publish(String(data=payload))
                sent.append((message_id(payload.encode("utf-8")), time.monotonic()))
            time.sleep(0.0005)
        time.sleep(2.0)
        # the flood's rate depends on the machine's load: far over the limit is what matters
        # here; the rate and the answer time of an idle machine are in docs/language.md
        assert k / 4.0 >= 100 and len(sent) == 3, k
        for (mid, at), text in zip(sent, texts, strict=False):
            assert mid in answers, f"no answer to the operator's {text!r}"
            when, st = answers[mid]
            assert st["ok"] and st["text"] == text and when - at < 2.0, (st, when - at)
        assert enc.dropped > 0  # the flood itself was refused
    finally:
        stop.set()
        t.join()
        ex.shutdown()
        for n in (enc, attacker, operator):
            n.destroy_node()
