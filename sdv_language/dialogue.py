"""What the car has been told and what it answers: the instruction in force, control
intents (stop, wait, go on, cancel) and a bare negation that contradicts what is in force.

Pure (no rclpy): the encoder node keeps one `Dialogue`, tells it every understood
instruction, intent and refusal, and publishes what it returns: the status the passenger
reads (`says`, one sentence saying what is in force now and what the car will do next;
`in_force`, the instruction's text or None) and, for an intent, the message the policy
obeys on instruction/intent. An instruction never stays in force silently after the
person contradicted it: "don't turn left" while "turn left at the next junction" is in
force cancels it (the car stops and asks), and says so.
"""

from __future__ import annotations

from dataclasses import dataclass, field

WAY = {"LEFT": "turn left", "RIGHT": "turn right", "STRAIGHT": "go straight"}
NOT_WAY = {"LEFT": "not turn left", "RIGHT": "not turn right", "STRAIGHT": "not go straight"}
INTENTS = ("stop", "wait", "resume", "cancel")


def plan_words(decisions: list[str]) -> str:
    """'turn left, then go straight'."""
    return ", then ".join(WAY.get(d, d.lower()) for d in decisions) or "drive on"


@dataclass
class Dialogue:
    current: str | None = None  # the instruction in force (the encoder's normalised text)
    decisions: list[str] = field(default_factory=list)
    held: str | None = None  # stop | wait while the car is held
    seq: int = 0  # intents sent so far

    def _status(self, ok: bool, understood: bool, says: str, **extra) -> dict:
        return {"ok": ok, "understood": understood, "in_force": self.current, "says": says, **extra}

    def instruction(self, text: str, decisions: list[str]) -> dict:
        """A new instruction is in force (and releases a stop or a wait)."""
        self.current, self.decisions, self.held = text, list(decisions), None
        return self._status(True, True, f"In force now: '{text}'; I will {plan_words(self.decisions)}.")

    def intent(self, name: str) -> tuple[dict, dict | None]:
        """(status, the intent message for the policy or None when there is nothing to do)."""
        if name not in INTENTS:
            raise ValueError(f"unknown intent {name!r}")
        cur = self.current
        if name in ("stop", "wait"):
            self.held = name
            what = "Stopping now" if name == "stop" else "Waiting here"
            tail = (
                f"; '{cur}' stays in force: say 'go on' to continue or give me a new instruction."
                if cur
                else "; nothing is in force: tell me where to go."
            )
            return self._status(True, True, what + tail, intent=name), self._send(name, cur)
        if name == "resume":
            if not cur:
                self.held = None
                return self._status(True, True, "Nothing to go on with: tell me where to go.", intent=name), None
            was, self.held = self.held, None
            says = f"Going on with '{cur}'." if was else f"I am already on my way: '{cur}'."
            return self._status(True, True, says, intent=name), self._send(name, cur)
        # cancel
        if not cur:
            return self._status(True, True, "Nothing to cancel: I wait for your instruction.", intent=name), None
        return self._cancel(f"Cancelled '{cur}': nothing is in force; I stop and wait for your next instruction.")

    def negation(self, negated: list[str], reason: str) -> tuple[dict, dict | None]:
        """A bare negation ('don't turn left'): it cancels an instruction in force that asks
        for one of the negated ways; otherwise it is answered and changes nothing."""
        if self.current and set(negated) & set(self.decisions):
            ways = " and ".join(NOT_WAY[d] for d in negated if d in NOT_WAY)
            return self._cancel(
                f"I will {ways}: '{self.current}' is cancelled, nothing is in force; I stop and wait: which way should I go?"
            )
        if self.current and negated:
            ways = " and ".join(NOT_WAY[d] for d in negated if d in NOT_WAY)
            return (
                self._status(
                    True,
                    True,
                    f"Understood, I will {ways}: '{self.current}' stays in force (it does not ask for that).",
                    negated=negated,
                ),
                None,
            )
        return self.refusal(reason), None

    def refusal(self, reason: str) -> dict:
        keep = f" Still in force: '{self.current}'." if self.current else " Nothing is in force."
        end = "" if reason.endswith((".", "?", "!")) else "."
        return self._status(False, False, f"I did not take that: {reason}{end}{keep}", reason=reason, current=self.current)

    def _cancel(self, says: str) -> tuple[dict, dict]:
        cancelled = self.current
        self.current, self.decisions, self.held = None, [], None
        return self._status(True, True, says, intent="cancel", cancelled=cancelled), self._send("cancel", cancelled)

    def _send(self, name: str, instruction: str | None) -> dict:
        self.seq += 1
        return {"intent": name, "instruction": instruction, "seq": self.seq}
