"""The learned understanding model as the encoder node's judge: a passenger's text in, the
same `Understanding` the rule gate gives out (so the node and the dialogue do not care which
judge spoke).

What it decides, and why:
  * an instruction read with a confidence at or above the checkpoint's threshold (chosen on
    the generated validation split, never on the held-out natural set) is put in force in
    the grammar's canonical words (`Reading.canonical_text`), which the encoder, the plan
    and the landmark decisions were trained on;
  * below the threshold it is not acted on: the answer asks back with the best reading
    ("did you mean: 'turn left at the next junction'?"), since a misread instruction is
    worse than any refusal;
  * "stop" is obeyed at any confidence the model gives it: stopping is the safe action, so
    a doubtful stop costs a pause and an ignored one could cost more;
  * the other intents, a bare negation and the refusal classes follow the threshold too;
    a refusal below it is answered with the general reason (what the car can be told);
  * a doubtful reading is taken when the rule gate reads the same plan or intent from the
    same words: two judges that agree (the rule gate alone never accepts or refuses);
  * the words handed on: where the rule gate (`understanding.understand`) reads the same
    text with the same plan, its normalised text, which is the passenger's own words in the
    grammar the policies were trained on (so an instruction the grammar can say drives
    exactly as before the learned judge); otherwise the reading's canonical words.
"""

from __future__ import annotations

from .reading import INTENT_KINDS, REASONS, REFUSAL_KINDS, Reading
from .tokenizer import Vocabulary
from .understanding import Understanding, decisions_in, understand
from .understanding_model import Understander

BUILDING_WORDS = ("house", "building", "garage", "station")  # sdv_sim.town.TYPES, word by word

MAX_PIECES = 60  # word pieces the model reads (MiniLM's 64 less [CLS], [SEP] and a margin)
UNSURE = "I am not sure what you mean: tell me which way to go (left, right or straight) and where"
NEGATION_REASON = "tell me which way to go rather than where not to"


YES = {
    "yes",
    "yeah",
    "yep",
    "yes please",
    "correct",
    "that's right",
    "thats right",
    "exactly",
    "sure",
    "yes that's right",
    "affirmative",
    "yes i did",
    "i did",
}
NO = {"no", "nope", "no thanks", "wrong", "that's wrong", "not that", "no i didn't", "no i did not"}
OFFER_S = 30.0  # a 'yes' later than this after the question confirms nothing


def confirmation(raw: str | bytes) -> bool | None:
    """True for a bare yes, False for a bare no, None for anything else (a closed class of
    answers to "did you mean ...?", not a vocabulary: anything more is judged as usual,
    and "right" is never a yes: it is a way)."""
    try:
        text = _text(raw).lower().strip(" .!?,")
    except ValueError:
        return None
    text = " ".join(text.replace(",", " ").split())
    if text in YES:
        return True
    if text in NO:
        return False
    return None


def _text(raw: str | bytes) -> str:
    if isinstance(raw, bytes):
        try:
            raw = raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise ValueError(f"the instruction is not UTF-8 text (byte {exc.start})") from None
    text = " ".join(raw.replace("\x00", " ").split())
    if not text:
        raise ValueError("empty instruction")
    if any(not c.isprintable() for c in text):
        raise ValueError("the instruction has control characters")
    return text


def _where(step: str) -> str:
    from .plan import step_features

    f = step_features(step)
    if f[4] or f[5]:
        return f"junction:{2 if f[4] else 3}"
    for k in range(3):
        if f[6 + k]:
            return f"side:{k + 1}"
    if f[9] and any(t in step.split() for t in BUILDING_WORDS):
        return "landmark"
    # a step with no place of its own: the plan counts it at the first junction that offers
    # its way (plan.py's "building" flag with no building named, as the grammar's "then
    # turn right"), i.e. side:1
    return "side:1" if f[9] else "next"


def rule_notation(text: str) -> str:
    """The plan of a normalised text as the hand-written readers see it (the natural set's
    notation: 'LEFT@next ; RIGHT@junction:2')."""
    from .plan import split_steps

    steps = []
    for part in split_steps(text):
        steps += [f"{d}@{_where(part)}" for d in decisions_in(part.split())]
    return " ; ".join(steps)


def same_plan(a: str, b: str) -> bool:
    """Two notations that drive alike: "at the light" is read as the next junction, and "the
    first junction offering the way" (side:1) as the next junction offering it."""
    norm = lambda p: p.replace("@light", "@next").replace("@side:1", "@next")  # noqa: E731
    return norm(a) == norm(b)


def judge(raw: str | bytes, understander: Understander, vocab: Vocabulary | None = None) -> Understanding:
    """What the car makes of one message, by the learned model (with `vocab`, the encoder's
    vocabulary, the words handed on are the passenger's own where the rule gate reads them
    alike)."""
    try:
        text = _text(raw)
    except ValueError as exc:
        return Understanding(False, reason=str(exc))
    if len(understander.tokenizer.pieces(text)) > MAX_PIECES:
        return Understanding(False, reason=f"that is too long for one instruction (at most about {MAX_PIECES // 2} words)")
    r = understander.read(text)
    u = from_reading(r, understander.threshold, text)
    if vocab is None or not (u.offer is not None or (u.understood and not u.intent)):
        return u
    g = understand(text, vocab)  # the rule gate's reading of the same words, once
    same_route = g.understood and not g.intent and same_plan(rule_notation(g.text), r.notation())
    if u.offer is not None:
        # doubtful, but the rule gate reads the same plan (or intent) from the same words:
        # two judges that agree are taken (on the validation split: 108 agreed, none wrong
        # but two mislabelled sentences; docs/language.md)
        offer = u.offer
        if offer.understood and (
            (g.understood and g.intent is not None and g.intent == offer.intent) or (same_route and not offer.intent)
        ):
            u = offer
            u.extra["agreed"] = True
    if u.understood and not u.intent:
        if same_route:
            u.text, u.corrected, u.ignored = g.text, g.corrected, g.ignored
            u.extra["words"] = "as said"
        else:
            u.extra["words"] = "canonical"
    return u


def from_reading(r: Reading, threshold: float, heard: str = "") -> Understanding:
    """The decision for one reading (pure: the model's part is done)."""
    extra = {"heard": heard, "reading": r.notation(), "confidence": round(r.confidence, 3)}
    sure = r.confidence >= threshold
    if r.kind == "stop" or (sure and r.kind in INTENT_KINDS):
        return Understanding(True, intent=r.kind, extra=extra)
    if not sure:
        if r.kind in REFUSAL_KINDS:
            return Understanding(False, reason=UNSURE, extra=extra)
        offer = from_reading(r, 0.0, heard)
        return Understanding(
            False,
            reason=f"I am not sure I understood: did you mean '{r.says()}'? Say yes, or say it again in other words",
            extra=extra | {"ask": r.says()},
            offer=offer,
        )
    if r.kind == "negation":
        return Understanding(False, reason=NEGATION_REASON, negated=list(r.negated), extra=extra)
    if r.kind in REFUSAL_KINDS:
        return Understanding(False, reason=REASONS[r.kind], extra=extra)
    return Understanding(True, text=r.canonical_text(), decisions=r.decisions, extra=extra)
