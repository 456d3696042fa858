"""Signed operator instructions (sdv_language.authentication) and the encoder's
authenticated mode: only the operator's signed text is put in force; unsigned, forged,
stale and replayed text is refused with a reason and the car never receives it."""

from __future__ import annotations

import json
import os
import stat
import time

import pytest

from sdv_language.authentication import (
    AuthenticationError,
    InstructionVerifier,
    generate_keypair,
    load_private_key,
    load_public_key,
    parse_envelope,
    sign,
    unwrap_unverified,
)


@pytest.fixture
def keys(tmp_path):
    op = tmp_path / "operator"
    other = tmp_path / "intruder"
    generate_keypair(str(op))
    generate_keypair(str(other))
    return op, other


def test_keypair_files_and_permissions(keys):
    op, _ = keys
    assert stat.S_IMODE(os.stat(op / "operator.key").st_mode) == 0o600
    with pytest.raises(FileExistsError):
        generate_keypair(str(op))
    load_private_key(str(op))  # a folder or the file itself
    load_public_key(str(op / "operator.pub"))
    with pytest.raises(AuthenticationError, match="cannot read"):
        load_public_key(str(op / "operator.key"))


def test_verifier_takes_the_operators_text_and_refuses_the_rest(keys):
    op, other = keys
    v = InstructionVerifier(load_public_key(str(op)), window_s=30)
    k, k2 = load_private_key(str(op)), load_private_key(str(other))
    now = time.time_ns()
    good = sign("turn left at the next junction", k, t_ns=now)
    assert v.verify(good, now_ns=now) == "turn left at the next junction"
    with pytest.raises(AuthenticationError, match="replayed"):
        v.verify(good, now_ns=now + 1000)
    with pytest.raises(AuthenticationError, match="unsigned"):
        v.verify(b"turn right at the light")
    with pytest.raises(AuthenticationError, match="forged.*signed by key"):
        v.verify(sign("turn right", k2, t_ns=now + 10), now_ns=now + 20)
    tampered = json.loads(sign("turn left", k, t_ns=now + 30))
    tampered["text"] = "turn right"
    with pytest.raises(AuthenticationError, match="forged"):
        v.verify(json.dumps(tampered), now_ns=now + 40)
    with pytest.raises(AuthenticationError, match="stale"):
        v.verify(sign("turn left", k, t_ns=now - 60 * 10**9), now_ns=now)
    with pytest.raises(AuthenticationError, match="malformed"):
        v.verify('{"sdv_signed": 1, "text": 3}')
    assert v.verify(sign("go straight", k, t_ns=now + 50), now_ns=now + 60) == "go straight"


def test_unverified_mode_reads_the_text_of_an_envelope(keys):
    op, _ = keys
    env = sign("take the second right", load_private_key(str(op)))
    assert unwrap_unverified(env.encode()) == b"take the second right"
    assert unwrap_unverified(b"turn left") == b"turn left"
    assert parse_envelope(b"\xff\xfe") is None


def test_keystore_and_say_clis(tmp_path, capsys):
    from sdv_language.keystore_cli import main

    assert main(["create", str(tmp_path / "k")]) == 0
    kid = capsys.readouterr().out.split()[2].rstrip(":")
    assert main(["show", str(tmp_path / "k")]) == 0
    assert capsys.readouterr().out.startswith(kid)
    assert main(["create", str(tmp_path / "k")]) == 2
    assert "already holds" in capsys.readouterr().err
    from sdv_language.say_cli import main as say

    assert say(["--key", str(tmp_path / "missing"), "turn left"]) == 2
    assert "cannot read" in capsys.readouterr().err


def test_only_the_operator_commands_the_car(ros_context, keys):
    """Real nodes on one domain: the encoder in authenticated mode, the operator, an
    intruder without a key, one with its own key, and one replaying the operator's message.
    The car (a subscriber of instruction/embedding, as the policy is) receives only the
    operator's instructions."""
    from conftest import spin_until
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter as P
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sdv_interfaces.msg import InstructionEmbedding
    from std_msgs.msg import String

    from sdv_language.encoder_node import LATCHED, InstructionEncoderNode

    ctx, _ = ros_context
    op, other = keys
    enc = InstructionEncoderNode(context=ctx, parameter_overrides=[P("operator_public_key", value=str(op / "operator.pub"))])
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    people = {n: Node(n, context=ctx) for n in ("operator", "no_key", "wrong_key", "replayer", "car")}
    pubs = {
        n: people[n].create_publisher(String, "instruction/text", qos) for n in ("operator", "no_key", "wrong_key", "replayer")
    }
    received: list[list[float]] = []
    status: list[dict] = []
    people["car"].create_subscription(
        InstructionEmbedding, "instruction/embedding", lambda m: received.append(m.embedding), LATCHED
    )
    people["car"].create_subscription(
        String,
        "instruction/status",
        lambda m: status.append(json.loads(m.data)),
        QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE),
    )
    ex = SingleThreadedExecutor(context=ctx)
    for n in (enc, *people.values()):
        ex.add_node(n)
    k_op, k_other = load_private_key(str(op)), load_private_key(str(other))

    def say(who: str, data: str, n_status: int) -> dict:
        pubs[who].publish(String(data=data))
        assert spin_until(ex, lambda: len(status) >= n_status, timeout=5.0), (who, status)
        return status[-1]

    try:
        assert spin_until(
            ex,
            lambda: (
                all(p.get_subscription_count() > 0 for p in pubs.values())
                and people["car"].count_publishers("instruction/status") > 0
            ),
            timeout=5.0,
        )
        time.sleep(0.3)
        ex.spin_once(timeout_sec=0.1)
        signed = sign("turn left at the next junction", k_op)
        assert say("operator", signed, 1)["ok"]
        assert spin_until(ex, lambda: len(received) == 1, timeout=5.0)
        answers = [
            say("no_key", "turn right at the next junction", 2),
            say("wrong_key", sign("turn right at the next junction", k_other), 3),
            say("replayer", signed, 4),
        ]
        assert [a["ok"] for a in answers] == [False, False, False]
        assert [a["reason"].split()[0] for a in answers] == ["unsigned", "forged", "replayed"]
        assert all(a["current"] == "turn left at the next junction" for a in answers)
        ex.spin_once(timeout_sec=0.2)
        assert len(received) == 1 and enc.current == "turn left at the next junction"
        assert say("operator", sign("take the second right", k_op), 5)["ok"]
        assert spin_until(ex, lambda: len(received) == 2, timeout=5.0)
        assert enc.current == "take the second right" and enc.refused == 3
    finally:
        ex.shutdown()
        for n in (enc, *people.values()):
            n.destroy_node()


def test_an_unreadable_operator_key_stops_the_encoder_in_one_line(tmp_path):
    import subprocess
    import sys

    from conftest import reserved_domain

    env = dict(os.environ, ROS_DOMAIN_ID=str(reserved_domain(19)), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    r = subprocess.run(
        [sys.executable, "-m", "sdv_language.encoder_node", "--ros-args", "-p", f"operator_public_key:={tmp_path / 'nope.pub'}"],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2, r.stderr
    lines = [ln for ln in (r.stdout + r.stderr).splitlines() if ln.strip() and "[INFO]" not in ln]
    assert len(lines) == 1 and "cannot read the operator's public key" in lines[0], lines
