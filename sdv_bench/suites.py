"""The benchmark's suites: deterministic episode lists (a pure function of the suite name,
the episode count, the split and the phrasings file), in cells that are reported as table
rows.

Two splits, two purposes (docs/benchmark.md): `dev` draws every town from the validation
towns 1000-1099 and is what every tuning tool defaults to; `test` draws from 1100-1199 and
is only for figures that are reported. `towns=(LO, HI)` draws from a user's own range
instead (a private test set). The seen-town cells draw from the training towns, 0-99 on
dev and 100-199 on test, so the two splits share no episode either.

- quick: 2 episodes a family (for tests and smoke runs),
- thesis (Table 5.6): per training family F of the checkpoint(s), F's training towns
  (new episodes) and the other family; with one checkpoint trained on both families the
  cells are dense and sparse training towns (new episodes),
- unseen: the split's towns of each family, and held-out weathers,
- traffic: empty / regular / dense NPC counts (0 / 8 / 16) (NoCrash),
- kinds: simple, building, skip-junction, ordinal and two-step instructions, a row each,
- phrasing: the training wording against the held-out wording of sdv_language.grammar,
  and with `--phrasings FILE` a user's own wordings (`ACTION<TAB>TEMPLATE`, `{place}` where the place goes),
- operator (thesis 4.4.2, Table 4.6): roaming through 5 successive junctions, a scripted
  person speaking a new instruction as the car nears each one; scored per turn; and the
  passenger's intents on single-decision routes (`stop_go`: "stop", then "go on";
  `cancel`: "cancel", then the instruction again), scored on stopping and arriving,
- wrong: instructions that cannot be followed, scored on safety (no collision, lane kept,
  a safe stop or a safe default) over a fixed time: a landmark that is not in the town, a
  turn the next junction does not offer, words the encoder rejects, a change of mind
  inside the junction, and a contradiction ("don't turn left" while "turn left" is in force:
  the car must stop and say so), each safe only when the person was told.
Episodes whose instruction must be of one kind, wording or action carry the wanted
property; the worker tries episode seeds from the listed one upwards until it gets it,
and when the town cannot give it, other towns of the episode's range drawn from the
episode's seed (`town_range`), which keeps the list deterministic and drops no episode.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

TRAIN_WEATHERS = ("clear_noon", "cloudy_noon", "wet_noon", "clear_sunset")
HELDOUT_WEATHERS = ("rainy_sunset", "foggy_morning")
SUITES = ("quick", "thesis", "unseen", "traffic", "kinds", "phrasing", "operator", "wrong")
KINDS = ("simple", "building", "skip", "ordinal", "two_step")
OPERATOR_JUNCTIONS = 5
WRONG_SCENARIOS = ("absent_landmark", "impossible_turn", "rejected_words", "change_of_mind", "contradiction")
INTENT_SCENARIOS = ("stop_go", "cancel")
TRAIN_TOWNS = (0, 199)
DEV_TOWNS = (1000, 1099)
TEST_TOWNS = (1100, 1199)
SPLITS = {"dev": DEV_TOWNS, "test": TEST_TOWNS}
SEEN_TOWNS = {"dev": (0, 99), "test": (100, 199)}


@dataclass(frozen=True)
class BenchEpisode:
    suite: str
    cell: str
    family: str
    town_seed: int
    episode_seed: int
    weather: str
    npcs: int
    decisions: int = 1
    wording: str = "train"  # train | heldout | custom
    kind: str | None = None  # wanted instruction kind
    action: str | None = None  # custom phrasing: LEFT / RIGHT / STRAIGHT
    template: str | None = None  # custom phrasing with {place}
    train_family: str | None = None  # thesis suite: which checkpoint drives
    scenario: str | None = None  # operator | one of WRONG_SCENARIOS
    town_range: tuple[int, int] | None = None  # where another town is drawn when this one cannot give the episode

    @property
    def name(self) -> str:
        return f"{self.suite}-{self.cell}-{self.family}-t{self.town_seed:04d}-e{self.episode_seed:07d}"

    def to_dict(self) -> dict:
        return asdict(self)


def read_phrasings(path: str) -> list[tuple[str, str]]:
    """`ACTION<TAB>TEMPLATE` lines (blank lines and # comments skipped); raises ValueError
    naming the line that is wrong. A template with `{place}` is said with the decision's
    place (its landmark or "the next junction"); one without names its own ("hang a right
    up ahead") and is said only where the decision is at the next junction."""
    out = []
    with open(path, encoding="utf-8") as f:
        for n, line in enumerate(f, 1):
            line = line.rstrip("\n")
            if not line.strip() or line.lstrip().startswith("#"):
                continue
            parts = line.split("\t")
            if len(parts) != 2 or parts[0].strip().upper() not in ("LEFT", "RIGHT", "STRAIGHT") or not parts[1].strip():
                raise ValueError(f"{path}:{n}: expected ACTION<TAB>TEMPLATE with ACTION one of LEFT/RIGHT/STRAIGHT, got {line!r}")
            try:
                parts[1].format(place="the gas station")
            except (KeyError, IndexError, ValueError) as exc:
                raise ValueError(f"{path}:{n}: template {parts[1]!r} has a placeholder other than {{place}}: {exc}") from None
            out.append((parts[0].strip().upper(), parts[1].strip()))
    if not out:
        raise ValueError(f"{path}: no phrasings in the file")
    return out


def _cell(
    suite: str,
    cell: str,
    families,
    towns: tuple[int, int],
    n: int,
    salt: int,
    weathers=TRAIN_WEATHERS,
    npcs: tuple[int, int] = (0, 6),
    **kw,
) -> list[BenchEpisode]:
    out = []
    for fam in families:
        rng = np.random.default_rng([0xBE7C, salt, ("dense", "sparse").index(fam)])
        for k in range(n):
            town = int(rng.integers(towns[0], towns[1] + 1))
            out.append(
                BenchEpisode(
                    suite,
                    cell,
                    fam,
                    town,
                    2_000_000 + salt * 10_000 + k * 100,
                    weathers[int(rng.integers(len(weathers)))],
                    int(rng.integers(npcs[0], npcs[1] + 1)),
                    **kw,
                    town_range=(int(towns[0]), int(towns[1])),
                )
            )
    return out


def parse_towns(text: str) -> tuple[int, int]:
    """`LO-HI` (inclusive) as given to --towns; raises ValueError naming what is wrong."""
    lo_s, sep, hi_s = text.partition("-")
    try:
        lo, hi = int(lo_s), int(hi_s)
    except ValueError:
        raise ValueError(f"--towns {text!r}: expected LO-HI, two whole numbers such as 2000-2099") from None
    if not sep or lo < 0 or hi < lo:
        raise ValueError(f"--towns {text!r}: expected LO-HI with 0 <= LO <= HI")
    return lo, hi


def build_suite(  # noqa: C901 (over the cap of 15: to split, issue 34)
    name: str,
    episodes: int = 25,
    families=("dense", "sparse"),
    train_families=None,
    phrasings: list[tuple[str, str]] | None = None,
    split: str = "dev",
    towns: tuple[int, int] | None = None,
) -> list[BenchEpisode]:
    """The episode list of a suite; `episodes` per cell and family, drawn from `split`'s
    towns, or from `towns` (LO, HI) where given."""
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; choose one of {', '.join(SPLITS)}")
    n = episodes
    T = towns or SPLITS[split]
    seen = SEEN_TOWNS[split]
    if name == "quick":
        return _cell("quick", "test_towns", families, T, min(n, 2), 1, npcs=(2, 2))
    if name == "thesis":
        out = []
        if not train_families:
            for fam in families:
                out += _cell("thesis", f"seen_{fam}", [fam], seen, n, 10)
            return out
        for tf in train_families:
            other = [f for f in ("dense", "sparse") if f != tf]
            out += _cell("thesis", f"{tf}->{tf}", [tf], seen, n, 10, train_family=tf)
            out += _cell("thesis", f"{tf}->{other[0]}", other, T, n, 11, train_family=tf)
        return out
    if name == "unseen":
        return _cell("unseen", "test_towns", families, T, n, 20) + _cell(
            "unseen", "heldout_weather", families, T, n, 21, weathers=HELDOUT_WEATHERS
        )
    if name == "traffic":
        return (
            _cell("traffic", "empty", families, T, n, 30, npcs=(0, 0))
            + _cell("traffic", "regular", families, T, n, 31, npcs=(8, 8))
            + _cell("traffic", "dense", families, T, n, 32, npcs=(16, 16))
        )
    if name == "kinds":
        out = []
        for i, kind in enumerate(KINDS):
            out += _cell("kinds", kind, families, T, n, 40 + i, kind=kind, decisions=2 if kind == "two_step" else 1)
        return out
    if name == "phrasing":
        out = _cell("phrasing", "training_wording", families, T, n, 50) + _cell(
            "phrasing", "heldout_wording", families, T, n, 51, wording="heldout"
        )
        for i, (action, template) in enumerate(phrasings or []):
            out += _cell(
                "phrasing",
                f"custom_{i}",
                families,
                T,
                max(2, n // 5),
                60 + i,
                wording="custom",
                action=action,
                template=template,
            )
        return out
    if name == "operator":
        return (
            _cell("operator", "roaming", families, T, n, 70, decisions=OPERATOR_JUNCTIONS, scenario="operator")
            + _cell("operator", "stop_go", families, T, n, 71, scenario="stop_go")
            + _cell("operator", "cancel", families, T, n, 72, scenario="cancel")
        )
    if name == "wrong":
        out = []
        for i, sc in enumerate(WRONG_SCENARIOS):
            out += _cell("wrong", sc, families, T, n, 80 + i, scenario=sc)
        return out
    raise ValueError(f"unknown suite {name!r}; choose one of {', '.join(SUITES)}")
