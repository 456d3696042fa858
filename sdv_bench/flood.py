"""An instruction flood: a neighbour on the domain publishing instruction/text as fast
as it is told (sdv-graph-bench --flood-hz; the hardening issue's flood figure).

    python -m sdv_bench.flood --domain 93 --hz 1000 --seconds 20

Publishes reliable, transient-local (the QoS the encoder takes) text that the encoder
would understand, paced to `--hz`, and prints how many it sent and at what rate.
"""

from __future__ import annotations

import argparse
import json
import signal
import time

from sdv_base.cli import HelpFormatter


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sdv-flood", description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--domain", type=int, required=True)
    ap.add_argument("--hz", type=float, default=1000.0)
    ap.add_argument("--seconds", type=float, default=30.0, help="stop after this long (or on SIGINT/SIGTERM)")
    a = ap.parse_args(argv)
    if not a.hz > 0 or not a.seconds > 0:
        ap.error("--hz and --seconds must be positive")
    import rclpy
    from rclpy.context import Context
    from std_msgs.msg import String

    from sdv_base.ros_graph import latched

    stop = [False]
    signal.signal(signal.SIGTERM, lambda *_: stop.__setitem__(0, True))
    signal.signal(signal.SIGINT, lambda *_: stop.__setitem__(0, True))
    ctx = Context()
    rclpy.init(context=ctx, domain_id=a.domain)
    node = rclpy.create_node("flood", context=ctx)
    pub = node.create_publisher(String, "instruction/text", latched(100))
    texts = [String(data=t) for t in ("turn right at the next junction", "take the second left", "go straight")]
    sent, t0 = 0, time.perf_counter()
    period = 1.0 / a.hz
    try:
        while not stop[0] and time.perf_counter() - t0 < a.seconds:
            pub.publish(texts[sent % len(texts)])
            sent += 1
            ahead = t0 + sent * period - time.perf_counter()
            if ahead > 0:
                time.sleep(ahead)
    finally:
        wall = time.perf_counter() - t0
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    print(json.dumps({"sent": sent, "seconds": round(wall, 2), "hz": round(sent / wall, 1) if wall else None}), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
