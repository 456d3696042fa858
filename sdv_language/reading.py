"""What a passenger meant, as a structure: the reading the learned understanding model
(`understanding_model.py`) gives a text, and the words the rest of sdv is told.

A reading is one *kind*:
  * ``instruction``: one to three steps, each an action (LEFT / RIGHT / STRAIGHT) and a
    place: the next junction, the light, the n-th junction ("skip one and turn left" is
    the second), the n-th turn to that side ("the second right"), or a landmark with the
    attributes said of it (size, colour, texture, type; any may be unsaid);
  * a control intent: ``stop`` (also "pull over"), ``wait``, ``resume``, ``cancel``;
  * ``negation``: a bare negation of one way ("don't turn left") with nothing to do
    instead; the dialogue cancels an instruction in force that asks for it;
  * a refusal class: ``impossible`` (a manoeuvre the car cannot do), ``unknown_place`` (a
    place the towns cannot have), ``ambiguous``, ``not_english``, ``not_instruction``.

Why a structure and not an embedding: the policies were trained on the grammar's canonical
wording (`grammar.py`) and the plan and landmark readers parse that wording, so an
instruction read from any phrasing is *rendered back* into the canonical words
(`canonical_text`): the encoder, the plan and the landmark decisions then see exactly the
text they were trained on, and no policy has to be retrained for a new way of speaking.

Pure: no torch, no rclpy.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from sdv_sim.town import COLORS, SIZES, TEXTURES, TYPES

KINDS = (
    "instruction",
    "stop",
    "wait",
    "resume",
    "cancel",
    "negation",
    "impossible",
    "unknown_place",
    "ambiguous",
    "not_english",
    "not_instruction",
)
INTENT_KINDS = ("stop", "wait", "resume", "cancel")
REFUSAL_KINDS = ("impossible", "unknown_place", "ambiguous", "not_english", "not_instruction")
ACTIONS = ("NONE", "LEFT", "RIGHT", "STRAIGHT")  # NONE: no such step
PLACES = ("next", "light", "junction", "side", "landmark")
COUNTS = (1, 2, 3)
MAX_STEPS = 3
# A landmark attribute's classes: index 0 is "not said".
ATTRIBUTES: dict[str, tuple[str, ...]] = {
    "size": ("",) + SIZES,
    "color": ("",) + COLORS,
    "texture": ("",) + tuple(t for t in TEXTURES if t != "plain"),
    "type": ("",) + TYPES,
}
ORDINAL_WORDS = ("next", "second", "third")
SIDE_ORDINALS = ("first", "second", "third")
CANONICAL_ACTION = {"LEFT": "turn left", "RIGHT": "turn right", "STRAIGHT": "drive straight"}
REASONS = {
    "impossible": "that is not something I can do: I turn left, turn right or go straight at junctions",
    "unknown_place": "the towns have no such place: I know junctions, lights and buildings "
    "(houses, buildings, garages, gas stations)",
    "ambiguous": "I could not tell which way you mean: say one way, left, right or straight",
    "not_english": "I only understand English: say where to go, e.g. 'turn left at the next junction'",
    "not_instruction": "that is not a driving instruction: tell me where to turn",
}


@dataclass(frozen=True)
class Landmark:
    """The attributes said of a building, in the town's words ("" where unsaid)."""

    size: str = ""
    color: str = ""
    texture: str = ""
    type: str = ""

    def words(self) -> str:
        """The town's word order ('small grey gallery house'); 'building' when only the
        other attributes were said ("the red one")."""
        if self.type == "gas station":
            return "gas station"
        said = [w for w in (self.size, self.color, self.texture) if w]
        return " ".join([*said, self.type or "building"])


@dataclass(frozen=True)
class Step:
    action: str  # LEFT / RIGHT / STRAIGHT
    place: str = "next"  # one of PLACES
    count: int = 1  # the n of the n-th junction or n-th turn to a side
    landmark: Landmark | None = None

    def canonical(self) -> str:
        """The step in the grammar's training wording."""
        act = CANONICAL_ACTION[self.action]
        if self.place == "light":
            return f"{act} at the light"
        if self.place == "landmark" and self.landmark is not None:
            return f"{act} at the {self.landmark.words()}"
        if self.place == "side" and self.action != "STRAIGHT":
            return f"take the {SIDE_ORDINALS[self.count - 1]} {self.action.lower()}"
        if self.place in ("junction", "side") and self.count > 1:
            return f"{act} at the {ORDINAL_WORDS[self.count - 1]} junction"
        return f"{act} at the next junction"

    def notation(self) -> str:
        """The natural set's notation: 'LEFT@next', 'RIGHT@junction:2', 'LEFT@landmark'."""
        if self.place in ("junction", "side"):
            if self.place == "junction" and self.count == 1:
                return f"{self.action}@next"
            return f"{self.action}@{self.place}:{self.count}"
        return f"{self.action}@{self.place}"


@dataclass(frozen=True)
class Reading:
    kind: str
    steps: tuple[Step, ...] = ()
    negated: tuple[str, ...] = ()  # for a negation: the ways it says not to go
    confidence: float = 1.0
    detail: dict = field(default_factory=dict, compare=False)  # each head's probability

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"unknown reading kind {self.kind!r}; one of {', '.join(KINDS)}")
        if (self.kind == "instruction") != bool(self.steps):
            raise ValueError("an instruction has steps and nothing else has")

    @property
    def decisions(self) -> list[str]:
        return [s.action for s in self.steps]

    def canonical_text(self) -> str:
        """What the encoder embeds: the steps in the grammar's words, joined by 'then'."""
        return " then ".join(s.canonical() for s in self.steps)  # normalised: as the rule gate hands on

    def notation(self) -> str:
        if self.kind == "instruction":
            return " ; ".join(s.notation() for s in self.steps)
        if self.kind in INTENT_KINDS:
            return f"intent:{self.kind}"
        if self.kind == "negation":
            return "refuse:ambiguous"  # said with nothing in force, it asks which way
        return f"refuse:{self.kind}"

    def says(self) -> str:
        """A passenger's reading of it, for asking back ("turn left at the next junction")."""
        if self.kind == "instruction":
            return self.canonical_text()
        if self.kind in INTENT_KINDS:
            return {"stop": "stop", "wait": "wait", "resume": "go on", "cancel": "cancel what is in force"}[self.kind]
        if self.kind == "negation":
            return "do not " + " or ".join(CANONICAL_ACTION[d] for d in self.negated)
        return REASONS[self.kind]
