"""policy/prediction as a typed message (sdv_interfaces/PolicyPrediction) and back as a
plain dict, so the node only translates and every reader (viewer, benchmark, demo,
latency probe) reads the same fields with numbers as numbers.

The dict keeps the key names the topic had as a DiagnosticArray (p_<command>,
p_light_<state>, <rule>_m, <rule>_reason, junctions_passed, ...), so logs and pictures
made from it read as before; a value that is absent on this frame (a lamp reader's
distance, the landmark evidence) is left out rather than sent as NaN.
"""

from __future__ import annotations

import math
from typing import Any

from builtin_interfaces.msg import Time
from sdv_interfaces.msg import PolicyPrediction, RuleVerdict

from sdv_control.policy.runtime.runner import PolicyOutput

NAN = float("nan")


def prediction_msg(out: PolicyOutput, stamp: Time, instruction_seq: int) -> PolicyPrediction:
    msg = PolicyPrediction()
    msg.header.stamp = stamp
    msg.header.frame_id = "base_link"
    msg.ok, msg.reason, msg.command = bool(out.ok), out.reason, out.command
    msg.steer, msg.throttle, msg.brake = float(out.steer), float(out.throttle), float(out.brake)
    msg.speed, msg.target_speed = float(out.speed), float(out.target_speed)
    msg.instruction_seq = int(instruction_seq)
    msg.stopped, msg.governing = out.stopped, out.governing or "network"
    msg.command_names = list(out.command_probs)
    msg.command_probs = [float(p) for p in out.command_probs.values()]
    msg.light_present, msg.light_state = float(out.light_present), out.light_state
    msg.light_names = list(out.light_probs)
    msg.light_probs = [float(p) for p in out.light_probs.values()]
    msg.light_distance_m = float(out.light_distance_m) if out.light_distance_m is not None else NAN
    msg.limit_present, msg.limit_kmh = float(out.limit_present), int(out.limit_kmh)
    progress = out.progress
    msg.has_progress = bool(progress)
    if progress:
        msg.junctions_passed = int(progress["junctions_passed"])
        msg.turns_made = int(progress["turns_made"])
        msg.step = int(progress["step"])
        msg.in_junction = bool(progress["in_junction"])
        msg.manoeuvres = [str(m) for m in progress["manoeuvres"]]
        msg.bends = int(progress.get("bends", 0))
    msg.landmark_evidence = float(progress["landmark_evidence"]) if "landmark_evidence" in progress else NAN
    msg.verdicts = [
        RuleVerdict(rule=v.rule, distance_m=float(v.distance_m), steer_added=float(v.steer_added), reason=v.reason)
        for v in out.verdicts
        if v.acting and v.distance_m is not None
    ]
    return msg


def prediction_dict(msg: PolicyPrediction) -> dict[str, Any]:
    """Every field a reader shows or scores, by the topic's historic key names."""
    d: dict[str, Any] = {
        "command": msg.command,
        "ok": bool(msg.ok),
        "reason": msg.reason,
        "steer": float(msg.steer),
        "throttle": float(msg.throttle),
        "brake": float(msg.brake),
        "speed": float(msg.speed),
        "target_speed": float(msg.target_speed),
        "light_present": float(msg.light_present),
        "light_state": msg.light_state,
        "limit_present": float(msg.limit_present),
        "limit_kmh": int(msg.limit_kmh),
        "instruction_seq": int(msg.instruction_seq),
        "stopped": msg.stopped,
        "governing": msg.governing,
    }
    d.update({f"p_{c}": float(p) for c, p in zip(msg.command_names, msg.command_probs, strict=False)})
    d.update({f"p_light_{c}": float(p) for c, p in zip(msg.light_names, msg.light_probs, strict=False)})
    if math.isfinite(msg.light_distance_m):
        d["light_distance_m"] = float(msg.light_distance_m)
    if msg.has_progress:
        d.update(
            junctions_passed=int(msg.junctions_passed),
            turns_made=int(msg.turns_made),
            step=int(msg.step),
            in_junction=bool(msg.in_junction),
            manoeuvres=list(msg.manoeuvres),
            bends=int(msg.bends),
        )
    if math.isfinite(msg.landmark_evidence):
        d["landmark_evidence"] = float(msg.landmark_evidence)
    for v in msg.verdicts:
        if v.rule == "lane_guard":  # a turn's exit guarded: its clearance and the steering added
            d.update(lane_clearance_m=float(v.distance_m), steer_added=float(v.steer_added))
        else:  # stop_sign_m, red_light_m, vehicle_ahead_m
            d[f"{v.rule}_m"] = float(v.distance_m)
        d[f"{v.rule}_reason"] = v.reason
    return d
