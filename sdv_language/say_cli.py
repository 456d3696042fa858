"""sdv-say: tell the running car what to do.

    sdv-say "take a left at the gas station"     # one shot
    sdv-say stop                                 # stop / wait / go on / cancel
    sdv-say -i                                   # a prompt; every line is sent
    sdv-say --key keys/ "turn left"              # signed with the operator's key
    sdv-say --domain 7 "turn left" --ros-args -r __ns:=/car1

Publishes on instruction/text (reliable, transient local) once the instruction_encoder is
discovered, and waits for the encoder's answer to its own message (matched by the id the
encoder gives every answer: the payload's SHA-256), re-sending it every 2 s until that
answer comes; the encoder answers a message again without acting on it twice. It prints
the answer (accepted, or the reason it was refused, and what is in force now) and exits
0 when the instruction was taken, 1 when it was refused and 3 when no encoder answered
within --wait seconds. With -i it prints every status as it comes, the policy's notices
too (why the car stopped, when an instruction is done). With --key (or
SDV_OPERATOR_KEY) every instruction is signed with the operator's Ed25519 key from
`sdv-keystore create`, which a car in authenticated mode requires. ROS arguments after
`--ros-args` (remapping, a namespace) are passed to rclpy; discovery is localhost-only
unless ROS_AUTOMATIC_DISCOVERY_RANGE says otherwise.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

from sdv_base.arguments import ros_domain_id
from sdv_base.cli import HelpFormatter, one_line_errors

RESEND_S = 2.0  # no answer this long after sending (the encoder discovered): send again
NO_ANSWER = 3


def describe(st: dict) -> str:
    """One line for a status on instruction/status."""
    if st.get("source") == "policy":
        return f"car: {st.get('notice')}"
    if st.get("ok"):
        extra = f" (unknown words: {', '.join(st['unknown_words'])})" if st.get("unknown_words") else ""
        if st.get("corrected"):
            extra += " (read " + ", ".join(f"{k!r} as {v!r}" for k, v in st["corrected"].items()) + ")"
        if st.get("ignored"):
            extra += " (ignored " + ", ".join(repr(k) for k in st["ignored"]) + ")"
        if st.get("intent"):
            return f"{st['intent']}: {st.get('says', '')}"
        dec = f" -> {', '.join(st['decisions'])}" if st.get("decisions") else ""
        return f"accepted: {st.get('text')!r}{dec}{extra}" + (f"; {st['says']}" if st.get("says") else "")
    said = st.get("says") or f"{st.get('reason')}; still following {st.get('current')!r}"
    return f"rejected: {said}"


@one_line_errors("sdv-say")
def main(argv: list[str] | None = None) -> int:  # noqa: C901 (over the cap of 15: to split, issue 34)
    from rclpy.utilities import remove_ros_args

    full = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(prog="sdv-say", description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("text", nargs="*", help="the instruction (omit with -i)")
    ap.add_argument("-i", "--interactive", action="store_true", help="prompt for instructions until EOF; print every status")
    ap.add_argument(
        "--wait",
        "--timeout",
        dest="wait",
        type=float,
        default=10.0,
        help="seconds to wait for the encoder to be discovered and to answer (default 10)",
    )
    ap.add_argument(
        "--domain",
        type=ros_domain_id,
        default=None,
        help="ROS domain id (default: $ROS_DOMAIN_ID, else 0)",
    )
    ap.add_argument(
        "--key",
        default=os.environ.get("SDV_OPERATOR_KEY") or None,
        help="sign with the operator's key (operator.key or its folder; default $SDV_OPERATOR_KEY)",
    )
    try:
        own = remove_ros_args(["sdv-say", *full])[1:]
    except Exception as exc:  # noqa: BLE001 - rclpy's UnknownROSArgsError ("--ros-args --domain 3"): one line
        print(f"sdv-say: bad ROS arguments: {str(exc).splitlines()[0] if str(exc) else exc!r}", file=sys.stderr)
        return 2
    a = ap.parse_args(own)
    if not a.text and not a.interactive:
        ap.error("give an instruction or -i")
    if not a.wait > 0:
        ap.error(f"--wait must be a positive number of seconds, not {a.wait}")
    signer: Callable[[str], str] | None = None
    if a.key:
        from sdv_language.authentication import AuthenticationError, load_private_key, sign

        try:
            key = load_private_key(a.key)
        except AuthenticationError as exc:
            print(f"sdv-say: {exc}", file=sys.stderr)
            return 2

        def sign_with_key(text: str) -> str:
            return sign(text, key)

        signer = sign_with_key
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    import rclpy
    from rclpy.node import Node
    from std_msgs.msg import String

    from sdv_base.ros_graph import INSTRUCTION, RELIABLE

    from .encoder_node import message_id

    ros_args = full[full.index("--ros-args") :] if "--ros-args" in full else []
    try:
        rclpy.init(args=["sdv-say", *ros_args], domain_id=a.domain)
    except Exception as exc:  # noqa: BLE001 - rclpy's own (UnknownROSArgsError, a bad remapping): one line
        print(
            f"sdv-say: bad ROS arguments {' '.join(ros_args[1:])!r}: {str(exc).splitlines()[0] if str(exc) else exc!r}",
            file=sys.stderr,
        )
        return 2
    node = Node("sdv_say")
    pub = node.create_publisher(String, "instruction/text", INSTRUCTION)
    answers: list[dict] = []
    printing = threading.Event()

    def on_status(msg: Any) -> None:
        try:
            st = json.loads(msg.data)
        except (ValueError, RecursionError):
            return
        if not isinstance(st, dict):
            return
        answers.append(st)
        if printing.is_set():
            print(f"\r{describe(st)}\ninstruction> ", end="", flush=True)

    status = node.create_subscription(String, "instruction/status", on_status, RELIABLE)

    def send(text: str) -> int:
        """0 taken, 1 refused, NO_ANSWER when no encoder answered within --wait."""
        payload = signer(text) if signer is not None else text
        want = message_id(payload.encode("utf-8"))
        deadline = time.monotonic() + a.wait
        # Both directions discovered before sending: the encoder must also know our status
        # subscription, or its (volatile) answer goes nowhere. Discovery is not symmetric
        # in time, so a short settle after both ends see each other.
        while (pub.get_subscription_count() == 0 or status.get_publisher_count() == 0) and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
        settle = time.monotonic() + 0.3
        while time.monotonic() < min(settle, deadline):
            rclpy.spin_once(node, timeout_sec=0.05)
        seen = len(answers)
        sent_at = -1e9
        mine: dict | None = None
        while mine is None and time.monotonic() < deadline:
            if pub.get_subscription_count() > 0 and time.monotonic() - sent_at >= RESEND_S:
                pub.publish(String(data=payload))
                sent_at = time.monotonic()
            rclpy.spin_once(node, timeout_sec=0.05)
            mine = next((st for st in answers[seen:] if st.get("id") == want), None)
        if mine is None:
            where = f"domain {a.domain if a.domain is not None else os.environ.get('ROS_DOMAIN_ID', '0')}"
            found = "no instruction_encoder found" if pub.get_subscription_count() == 0 else "the encoder did not answer"
            print(f"sdv-say: {found} within {a.wait:g} s on {where} (is the graph running?); nothing was taken", file=sys.stderr)
            return NO_ANSWER
        if mine.get("ok"):
            if not printing.is_set():
                print(describe(mine))
            return 0
        if not printing.is_set():
            print(describe(mine), file=sys.stderr)
        return 1

    rc = 0
    try:
        if a.interactive:
            printing.set()
            stop = threading.Event()

            def spin() -> None:
                while not stop.is_set():
                    rclpy.spin_once(node, timeout_sec=0.05)

            spinner = threading.Thread(target=spin)
            spinner.start()  # every status printed as it comes, while the prompt waits for a line
            print("instruction> ", end="", flush=True)
            for line in sys.stdin:
                if line.strip():
                    payload = signer(line.strip()) if signer is not None else line.strip()
                    pub.publish(String(data=payload))
                print("instruction> ", end="", flush=True)
            time.sleep(min(a.wait, 1.0))  # the last answer still printed
            stop.set()
            spinner.join()
            print()
        else:
            rc = send(" ".join(a.text))
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return rc


if __name__ == "__main__":
    raise SystemExit(main())
