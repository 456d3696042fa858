"""The policy's run-time configuration in one frozen value, built in one place
(`RunnerConfig.build`) and used by the node, the CLIs and the benchmark, so that every way
of running the policy has the same defaults and the same refusals.

The rules of the road act only where decisions are supervised (`supervised`,
`landmarks`): they need the supervisor's plan and its junction count. Asked for in
another mode, a rule is refused in one line rather than silently not run; left to the
default, each mode gets the rules it can run (none for `network` and `counted`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

from sdv_control.policy.network.checkpoint import CHECKPOINT_DIR, MAIN_DRIVER

DECISION_MODES = ("network", "counted", "supervised", "landmarks")
# better on the whole benchmark once the reader reads the whole road (docs/experiments)
DEFAULT_DECISION = "landmarks"
LONGITUDINAL = ("target_speed", "direct")
RULES = ("stop_sign", "red_light", "vehicle_ahead", "lane_guard")
RULE_MODES = ("supervised", "landmarks")  # the decision modes the rules act in
# vehicle_ahead is off by default: it deadlocks with cars that wait for this one (docs/policy.md)
DEFAULT_RULES = ("stop_sign", "red_light", "lane_guard")
LANDMARK_CHECKPOINT = os.path.join(CHECKPOINT_DIR, "landmark.pt")
STOP_CHECKPOINT = os.path.join(CHECKPOINT_DIR, "stop.pt")


def parse_rules(text: str) -> tuple[str, ...] | None:
    """The `rules` parameter: "default" (the mode's defaults) -> None, "none" or "" -> (),
    else comma- or space-separated rule names."""
    text = text.strip()
    if text == "default":
        return None
    if text in ("", "none"):
        return ()
    names = tuple(n for n in text.replace(",", " ").split() if n)
    unknown = [n for n in names if n not in RULES]
    if unknown:
        raise ValueError(f"unknown rule {unknown[0]!r}; choose from {', '.join(RULES)}, 'default' or 'none'")
    return names


def rules_text(decision: str, vehicle_ahead: bool = False, lane_guard: bool = True) -> str:
    """The `rules` parameter for the CLIs' switches (sdv-benchmark --vehicle-rule,
    --no-lane-guard): "default" when both are at their defaults (or only a rule is
    dropped in a mode that runs none), else the default rules with vehicle_ahead added or
    lane_guard dropped (vehicle_ahead in a mode that runs no rules is then refused)."""
    if not vehicle_ahead and (lane_guard or decision not in RULE_MODES):
        return "default"
    names = [r for r in DEFAULT_RULES if r != "lane_guard" or lane_guard]
    return ",".join(names + (["vehicle_ahead"] if vehicle_ahead else [])) or "none"


@dataclass(frozen=True)
class RunnerConfig:
    """`rules`: None for the decision mode's defaults (DEFAULT_RULES where rules act, none
    elsewhere), else the rules to run. `stop_checkpoint` is the stop-sign reader the
    `stop_sign` rule reads from. `longitudinal`: `target_speed` drives the pedals from the
    target-speed head, `direct` from the control head's throttle and brake (thesis).
    `agent`, when given, refuses a checkpoint of another agent."""

    checkpoint: str = MAIN_DRIVER  # the shipped main driver, the node's default too
    decision: str = DEFAULT_DECISION
    rules: tuple[str, ...] | None = None
    longitudinal: str = "target_speed"
    agent: str | None = None
    landmark_checkpoint: str = LANDMARK_CHECKPOINT
    stop_checkpoint: str = STOP_CHECKPOINT
    threads: int | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        if self.decision not in DECISION_MODES:
            raise ValueError(f"unknown decision mode {self.decision!r}; choose one of {', '.join(DECISION_MODES)}")
        if self.longitudinal not in LONGITUDINAL:
            raise ValueError(f"unknown longitudinal mode {self.longitudinal!r}; choose one of {', '.join(LONGITUDINAL)}")
        if self.rules is not None:
            unknown = [r for r in self.rules if r not in RULES]
            if unknown:
                raise ValueError(f"unknown rule {unknown[0]!r}; choose from {', '.join(RULES)}")
            if self.rules and self.decision not in RULE_MODES:
                raise ValueError(
                    f"rule {self.rules[0]} cannot act under decision {self.decision}: the rules act only under "
                    f"{' or '.join(RULE_MODES)} decisions (set rules to none, or choose one of those)"
                )
            if "stop_sign" in self.rules and not self.stop_checkpoint:
                raise ValueError("rule stop_sign needs the stop-sign reader: stop_checkpoint is empty")

    @classmethod
    def build(
        cls,
        checkpoint: str = MAIN_DRIVER,
        decision: str = DEFAULT_DECISION,
        rules: str | tuple[str, ...] | None = None,
        **kw: Any,
    ) -> RunnerConfig:
        """The one place a configuration is made from user-facing values (the node's
        parameters, a CLI's flags): `rules` may be the parameter's text."""
        if isinstance(rules, str):
            rules = parse_rules(rules)
        return cls(checkpoint=checkpoint, decision=decision, rules=rules, **kw)

    def rules_for(self, memory: bool, lamp: bool) -> tuple[str, ...]:
        """The rules this configuration runs on a checkpoint: `memory` (a memory policy,
        the only one with a supervisor) and `lamp` (it has the lamp reader the red-light
        rule reads). An explicit rule the checkpoint cannot run is refused; a default one
        it cannot run is left out (a policy without a lamp reader has no red-light rule)."""
        if self.rules is None:
            if not memory or self.decision not in RULE_MODES:
                return ()
            runnable = {"red_light": lamp, "stop_sign": bool(self.stop_checkpoint)}
            return tuple(r for r in DEFAULT_RULES if runnable.get(r, True))
        if self.rules and not memory:
            raise ValueError(f"rule {self.rules[0]} needs a memory policy (its supervisor); {self.checkpoint} is not one")
        if "red_light" in self.rules and not lamp:
            raise ValueError(f"rule red_light reads the lamp reader, which {self.checkpoint} does not have")
        return self.rules
