"""sdv-say: tell the running car what to do.

    sdv-say "take a left at the gas station"     # one shot
    sdv-say -i                                   # a prompt; every line is sent
    sdv-say --key keys/ "turn left"              # signed with the operator's key

Publishes on instruction/text (reliable, transient local, so an encoder that starts
later still gets the last one) and prints what the instruction_encoder answers on
instruction/status (accepted, or the reason it was rejected). With --key (or
SDV_OPERATOR_KEY) every instruction is signed with the operator's Ed25519 key from
`sdv-keystore create`, which a car in authenticated mode requires.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import Any, Callable

from sdv_sim.cli import one_line_errors

LATCH = None


@one_line_errors("sdv-say")
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sdv-say", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("text", nargs="*", help="the instruction (omit with -i)")
    ap.add_argument("-i", "--interactive", action="store_true", help="prompt for instructions until EOF")
    ap.add_argument("--wait", type=float, default=3.0, help="seconds to wait for the encoder's answer")
    ap.add_argument(
        "--key",
        default=os.environ.get("SDV_OPERATOR_KEY") or None,
        help="sign with the operator's key (operator.key or its folder; default $SDV_OPERATOR_KEY)",
    )
    a = ap.parse_args(argv)
    if not a.text and not a.interactive:
        ap.error("give an instruction or -i")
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
    import rclpy
    from rclpy.node import Node
    from sdv_sim.ros_graph import INSTRUCTION, RELIABLE
    from std_msgs.msg import String

    rclpy.init()
    node = Node("sdv_say")
    pub = node.create_publisher(String, "instruction/text", INSTRUCTION)
    answers: list[dict] = []

    def on_status(msg: Any) -> None:
        st = json.loads(msg.data)
        if "understood" in st:  # the encoder's answer (the policy also tells why it stopped)
            answers.append(st)

    status = node.create_subscription(String, "instruction/status", on_status, RELIABLE)

    def send(text: str) -> bool:
        deadline = time.monotonic() + a.wait
        # Both directions discovered before sending: the encoder must also know our status
        # subscription, or its (volatile) answer goes nowhere. Discovery is not symmetric
        # in time, so a short settle after both ends see each other.
        while (pub.get_subscription_count() == 0 or status.get_publisher_count() == 0) and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
        settle = time.monotonic() + 0.3
        while time.monotonic() < min(settle, deadline):
            rclpy.spin_once(node, timeout_sec=0.05)
        answers.clear()
        pub.publish(String(data=signer(text) if signer is not None else text))
        while not answers and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
        if not answers:
            print("sent; no instruction_encoder answered (is the graph running?)")
            return True
        ans = answers[-1]
        if ans.get("ok"):
            extra = f" (unknown words: {', '.join(ans['unknown_words'])})" if ans.get("unknown_words") else ""
            if ans.get("corrected"):
                extra += " (read " + ", ".join(f"{k!r} as {v!r}" for k, v in ans["corrected"].items()) + ")"
            if ans.get("ignored"):
                extra += " (ignored " + ", ".join(repr(k) for k in ans["ignored"]) + ")"
            dec = f" -> {', '.join(ans['decisions'])}" if ans.get("decisions") else ""
            print(f"accepted: {ans['text']!r}{dec}{extra}")
            return True
        print(f"rejected: {ans['reason']}; still following {ans.get('current')!r}", file=sys.stderr)
        return False

    ok = True
    try:
        if a.interactive:
            print("instruction> ", end="", flush=True)
            for line in sys.stdin:
                if line.strip():
                    send(line.rstrip("\n"))
                print("instruction> ", end="", flush=True)
            print()
        else:
            ok = send(" ".join(a.text))
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
