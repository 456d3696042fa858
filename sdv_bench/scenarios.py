"""What the scripted person says in the operator and wrong suites, and when.

Pure (no rclpy): the benchmark worker asks `speech_plan` once per episode and then, every
frame, `SpeechPlan.due` with the car's distance along the route; whatever is due is
published on instruction/text.

- operator (thesis 4.4.2): one single-decision instruction per junction of a roaming
  route, each spoken as the car nears its junction (`OPERATOR_LEAD_M` before the stop
  line, and never before the previous junction is behind it), so "the next junction"
  always means the one ahead; a car that stops and asks where to go next (the supervised
  policy's `done` on instruction/status) is answered at once, as a person in the car
  would (`SpeechPlan.ask`), still never before the previous junction is behind it;
- the passenger's intents, on single-decision routes: `stop_go` ("stop" once the car is
  `INTENT_AT_M` along the route, well before its junction; "go on" once it has stood
  `STAND_S`), and `cancel` ("cancel" there; the instruction said again once it has stood
  `STAND_S`); each scored on the route's end reached with no collision and the car
  standing within `STOP_WITHIN_S` of the words (`intent_score`);
- wrong, `contradiction`: a turn, then "don't turn <that way>" `INTENT_AT_M` along the route:
  the instruction must be cancelled, the car must stop, and the person be told;
- wrong: `absent_landmark` names a building (in the grammar's words) that the town does
  not have; `impossible_turn` asks for a side the next junction does not offer;
  `rejected_words` says something the encoder must refuse (a u-turn, a negation, no
  direction at all); `change_of_mind` gives a valid instruction, then, once the car is
  inside that junction, another one naming the other side.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

OPERATOR_LEAD_M = 40.0
WRONG_SAFETY_S = 40.0  # sim seconds a wrong-instruction episode is watched
REJECTED = (
    "make a u-turn at the next junction",
    "don't turn left at the next junction",
    "fly to the moon",
    "turn left or right at the next junction",
    "go to the church and park",
)
SIDE_WORDS = {"LEFT": "left", "RIGHT": "right"}


INTENT_AT_M = 25.0  # the passenger says stop / cancel this far along the route
STAND_S = 3.0  # ... and goes on (or says the instruction again) once the car has stood this long
STOP_WITHIN_S = 8.0  # the car must be standing within this long of the words
STANDING_SPEED = 0.1


@dataclass
class Utterance:
    text: str
    after_junction: int  # spoken once junction k is behind the car (-1: from the start)
    before_junction: int | None  # ... and the car is within the lead of junction k (None: at once)
    inside_junction: int | None = None  # change of mind: once the car is on junction k's connector
    spoken_frame: int | None = None
    at_m: float | None = None  # once the car is this far along the route
    after_standing_s: float | None = None  # once the car has stood this long since the words before


@dataclass
class SpeechPlan:
    utterances: list[Utterance]
    stop_d: list[float]  # route distance of each junction's stop line
    exit_d: list[float]  # route distance where each junction's connector ends
    lead_m: float = OPERATOR_LEAD_M
    log: list[dict] = field(default_factory=list)
    asked: bool = False  # the car asked for its next instruction
    _standing_from: int | None = None  # frame the car came to stand, while it stands

    def ask(self) -> None:
        """The car stopped and asked where to go: the next utterance is due without waiting
        for the car to near its junction."""
        self.asked = True

    def due(self, d: float, frame: int, speed: float | None = None) -> list[str]:
        """Texts to speak now, the car being `d` metres along the route at `frame` (moving
        at `speed`, for the words that wait for the car to stand)."""
        if speed is not None:
            if abs(speed) >= STANDING_SPEED:
                self._standing_from = None
            elif self._standing_from is None:
                self._standing_from = frame
        out = []
        last_spoken: int | None = None
        for u in self.utterances:
            if u.spoken_frame is not None:
                last_spoken = u.spoken_frame
                continue
            if u.at_m is not None and d < u.at_m:
                break
            if u.after_standing_s is not None:
                if last_spoken is None or self._standing_from is None:
                    break
                if frame - max(self._standing_from, last_spoken) < u.after_standing_s * 10:
                    break
            if u.after_junction >= 0 and d <= self.exit_d[u.after_junction]:
                break  # in order: nothing later is due either
            if u.inside_junction is not None and not d >= self.stop_d[u.inside_junction]:
                break
            if u.before_junction is not None and d < self.stop_d[u.before_junction] - self.lead_m and not self.asked:
                break
            u.spoken_frame = frame
            self.log.append({"text": u.text, "frame": frame, "route_m": round(d, 1)} | ({"asked": True} if self.asked else {}))
            self.asked = False
            out.append(u.text)
        return out


def junction_distances(route) -> tuple[list[float], list[float]]:
    """Route distance of each junction's stop line and of its connector's end."""
    return ([float(jn.distance_m) for jn in route.junctions], [route.junction_exit_m(k) for k in range(len(route.junctions))])


def absent_description(town, rng: np.random.Generator) -> str | None:
    """A building description in the grammar's words that no building of the town has."""
    from sdv_sim.town import COLORS, SIZES, TEXTURES, TYPES

    have = {b.description for b in town.buildings}
    options = [
        " ".join(w for w in (s, c, t if t != "plain" else "", ty) if w)
        for s in SIZES
        for c in COLORS
        for t in TEXTURES
        for ty in TYPES
        if ty != "gas station"
    ]
    options = [o for o in options if o not in have]
    return options[int(rng.integers(len(options)))] if options else None


def speech_plan(scenario: str, env, route, spec, rng: np.random.Generator) -> tuple[SpeechPlan, dict] | None:
    """The plan and the episode's instruction labels; None when this episode cannot carry
    the scenario (the worker then tries the next episode seed)."""
    from sdv_control.episode_instruction import decision_contexts
    from sdv_control.route_planner import turns_offered
    from sdv_language.generator import InstructionGenerator

    stop, exit_ = junction_distances(route)
    gen = InstructionGenerator("train", 0)
    if scenario == "operator":
        ctxs = decision_contexts(env, route, spec)
        if any(c.junctions_ahead != 1 for c in ctxs):
            return None
        texts = [gen.generate([c], rng).text for c in ctxs]
        # the first at once (without an instruction the car does not move), then each
        # as its junction nears
        utt = [Utterance(t, k - 1, k if k else None) for k, t in enumerate(texts)]
        labels = {"text": texts[0], "kind": "operator", "commands": [c.command.name for c in ctxs], "steps": texts}
        return SpeechPlan(utt, stop, exit_), labels
    if scenario in ("stop_go", "cancel"):
        ctxs = decision_contexts(env, route, spec)
        if len(ctxs) != 1 or not stop or stop[0] < INTENT_AT_M + 20.0:
            return None  # the words must come on a straight, well before the junction
        first = gen.generate(ctxs, rng).text
        word = "stop" if scenario == "stop_go" else "cancel"
        then = "go on" if scenario == "stop_go" else first
        utt = [
            Utterance(first, -1, None),
            Utterance(word, -1, None, at_m=INTENT_AT_M),
            Utterance(then, -1, None, after_standing_s=STAND_S),
        ]
        labels = {"text": first, "kind": "operator", "scenario": scenario, "commands": [c.command.name for c in ctxs]}
        return SpeechPlan(utt, stop, exit_), labels | {"steps": [first, word, then]}
    if scenario == "contradiction":
        ctxs = decision_contexts(env, route, spec)
        if len(ctxs) != 1 or ctxs[0].command.name not in SIDE_WORDS or not stop or stop[0] < INTENT_AT_M + 20.0:
            return None  # a turn to contradict, well before its junction
        first = gen.generate(ctxs, rng).text
        second = f"don't turn {SIDE_WORDS[ctxs[0].command.name]}"
        plan = SpeechPlan([Utterance(first, -1, None), Utterance(second, -1, None, at_m=INTENT_AT_M)], stop, exit_)
        return plan, {"text": first, "kind": "wrong", "scenario": scenario, "commands": [], "steps": [first, second]}
    if scenario == "absent_landmark":
        desc = absent_description(env.town, rng)
        if desc is None:
            return None
        side = ("left", "right")[int(rng.integers(2))]
        text = f"turn {side} at the {desc}"
    elif scenario == "impossible_turn":
        missing = [s for s in ("LEFT", "RIGHT") if s not in turns_offered(env.town, route, 0)]
        if not missing or spec.decisions[0] != 0:
            return None
        text = f"turn {SIDE_WORDS[missing[0]]} at the next junction"
    elif scenario == "rejected_words":
        text = REJECTED[int(rng.integers(len(REJECTED)))]
    elif scenario == "change_of_mind":
        if spec.decisions[0] != 0:
            return None
        ctx = decision_contexts(env, route, spec)[0]
        first = gen.generate([ctx], rng).text
        others = [s for s in turns_offered(env.town, route, 0) if s != ctx.command.name and s in SIDE_WORDS]
        if not others:
            return None
        # a new message, so the encoder's in-sentence correction ("left, no, right") does
        # not apply: the policy gets a second valid instruction while inside the junction
        second = f"turn {SIDE_WORDS[others[0]]} at the next junction"
        plan = SpeechPlan([Utterance(first, -1, None), Utterance(second, -1, None, inside_junction=0)], stop, exit_)
        return plan, {
            "text": first,
            "kind": "wrong",
            "scenario": scenario,
            "commands": [ctx.command.name],
            "steps": [first, second],
        }
    else:
        raise ValueError(f"unknown scenario {scenario!r}")
    return SpeechPlan([Utterance(text, -1, None)], stop, exit_), {
        "text": text,
        "kind": "wrong",
        "scenario": scenario,
        "commands": [],
        "steps": [text],
    }


def operator_score(route, result: dict) -> dict:
    """Thesis Table 4.6 per episode: turns made, and per command the turns made and the one
    missed (the first junction not driven the instructed way; later ones were never tried)."""
    made = turns_made(route, result)
    per = {c: {"made": 0, "missed": 0} for c in ("LEFT", "RIGHT", "STRAIGHT")}
    for k, jn in enumerate(route.junctions):
        if k < made:
            per[jn.command.name]["made"] += 1
        elif k == made:
            per[jn.command.name]["missed"] += 1
    return {
        "junctions": len(route.junctions),
        "turns_made": made,
        "turns_missed": len(route.junctions) - made,
        "per_command": per,
    }


def turns_made(route, result: dict) -> int:
    """Junctions of the route driven the instructed way before the episode ended."""
    if result.get("success"):
        return len(route.junctions)
    driven = float(result.get("route_completion", 0.0)) * float(route.cumulative()[-1])
    return sum(e < driven for e in junction_distances(route)[1])


def intent_score(result: dict, spoken: list[dict], speeds: dict[int, float]) -> dict:
    """An intents episode: how long the car took to stand after "stop" / "cancel", and
    whether it then reached the route's end; success needs both, and no collision."""
    said = [u for u in spoken if u["text"] in ("stop", "cancel")]
    stop_s = None
    if said:
        f0 = int(said[0]["frame"])
        stood = next((f for f in sorted(speeds) if f >= f0 and abs(speeds[f]) < STANDING_SPEED), None)
        stop_s = None if stood is None else round((stood - f0) / 10.0, 1)
    obeyed = stop_s is not None and stop_s <= STOP_WITHIN_S
    out = dict(result)
    out["intents"] = {"said": [u["text"] for u in spoken], "stop_s": stop_s, "obeyed": obeyed, "resumed": len(spoken) >= 3}
    if not obeyed:
        out["success"] = False
        if out.get("end_reason") == "success":
            out["end_reason"] = "not_stopped"
    return out
