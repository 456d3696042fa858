"""How the rules' verdicts become the pedals: the most restrictive verdict wins and is
named (`Pedals.governing`, published in policy/prediction), as openpilot's longitudinal
planner names the source of its target."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from sdv_control.policy.rules.evidence import Verdict
from sdv_control.policy.rules.stop_sign import DECEL as STOP_DECEL
from sdv_control.policy.rules.stop_sign import GO_SPEED as STOP_GO_SPEED

BRAKE_TO_STOP_FROM = 0.8  # share of a rule's planned deceleration from which it brakes itself


@dataclass(frozen=True)
class Pedals:
    target: float
    throttle: float
    brake: float
    governing: str  # the rule whose verdict set them; "" where the network's stand


def obey(
    verdicts: list[Verdict],
    target: float,
    throttle: float,
    brake: float,
    speed: float,
    horizon: float,
    pedals_for: Callable[[float, float, float], tuple[float, float]],
) -> Pedals:
    """The target and pedals once the speed rules have had their say. Once a rule needs
    BRAKE_TO_STOP_FROM of its planned deceleration the car brakes with what it needs (a
    cap alone is followed with a lag and crossed the line at 0.7-0.9 m/s), or with the
    network's own brake where that is harder; else the lowest cap; a rule that has just
    let the car go from a standstill floors the target at STOP_GO_SPEED while no rule caps
    it. The first rule with the largest need (or the lowest cap) is the one named."""
    if not verdicts:
        return Pedals(target, throttle, brake, "")
    needer = max(verdicts, key=lambda v: v.decel_mps2)
    capper = min(verdicts, key=lambda v: v.cap_mps)
    need, cap = needer.decel_mps2, capper.cap_mps
    if need >= BRAKE_TO_STOP_FROM * STOP_DECEL and speed > 0.3:
        rule_throttle, rule_brake = pedals_for(0.0, speed, speed / min(need, 7.0))  # that deceleration, to the spot
        # never a weaker brake than the network's own (a car stopped ahead of the sign)
        return Pedals(0.0, min(rule_throttle, throttle), max(rule_brake, brake), needer.rule)
    if cap < target:
        return Pedals(cap, *pedals_for(cap, speed, horizon), capper.rule)
    goer = next((v for v in verdicts if v.going), None)
    if math.isinf(cap) and goer is not None and target < STOP_GO_SPEED:
        return Pedals(STOP_GO_SPEED, *pedals_for(STOP_GO_SPEED, speed, horizon), goer.rule)
    return Pedals(target, throttle, brake, "")
