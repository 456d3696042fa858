"""Language: grammar, phrasing split, tokenizer and validation, generator labels,
landmark choice, encoder and checkpoints."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from sdv_language import grammar as g
from sdv_language.encoder import EncoderCheckpointError, EncoderConfig, InstructionEncoder, batch_ids, embed_text, load, save
from sdv_language.generator import DecisionContext, InstructionGenerator
from sdv_language.landmarks import Seen, choose_landmark
from sdv_language.text_dataset import sample_instructions
from sdv_language.tokenizer import InstructionError, Vocabulary, normalize, tokenize, validate
from sdv_sim.commands import LowLevelCommand as C

VOCAB = Vocabulary.from_grammar()


def _roundtrip(text: str) -> None:
    toks = tokenize(normalize(text))
    assert toks and not VOCAB.unknown(toks), (text, VOCAB.unknown(toks))
    assert VOCAB.decode(VOCAB.encode(toks)) == toks


def test_every_template_generates_and_round_trips():
    actions = {c: g.ACTIONS[c] + g.HELDOUT_ACTIONS[c] for c in g.ACTIONS}
    nouns = g.SIMPLE_PLACE_NOUNS + g.HELDOUT_PLACE_NOUNS + ("small grey gallery house", "gas station")
    n = 0
    for tpl, (_cmd, acts), prep, noun in itertools.product(
        g.TEMPLATES + g.HELDOUT_TEMPLATES, actions.items(), g.PREPOSITIONS + g.HELDOUT_PREPOSITIONS, nouns
    ):
        for act in acts:
            _roundtrip(tpl.format(action=act, place=f"{prep} the {noun}", noun=noun))
            n += 1
    for tpl in g.ORDINAL_TEMPLATES + g.HELDOUT_ORDINAL_TEMPLATES:
        for o, side in itertools.product(g.ORDINALS, g.SIDES.values()):
            _roundtrip(tpl.format(ordinal=o, side=side))
    for act in actions[C.STRAIGHT]:
        _roundtrip(g.STRAIGHT_ON_STREET.format(action=act))
    for then in g.THEN + g.HELDOUT_THEN:
        _roundtrip(f"turn left at the gas station, {then} take a right at the next junction")
    assert n > 500
    # The thesis' own examples (Table 5.3) are in the grammar.
    for t in (
        "keep going straight from the big white building",
        "take a left at the next intersection",
        "at the gas station, make a right",
        "turn right from the next junction",
        "head straight on this street",
        "from the small grey gallery house, turn left",
    ):
        _roundtrip(t)


def test_phrasing_split_is_explicit_seeded_and_disjoint():
    assert g.split_pairs(0) == g.split_pairs(0) and g.split_pairs(0) != g.split_pairs(1)
    held_actions = {a for v in g.HELDOUT_ACTIONS.values() for a in v}
    train = sample_instructions(3000, "train", seed=3)
    for ins in train:
        assert not ins.heldout_wording, ins.text
        assert not any(a in ins.text for a in held_actions)
        assert not any(
            t.split("{")[0].strip() and t.split("{")[0].strip() in ins.text for t in g.HELDOUT_TEMPLATES if not t.startswith("{")
        )
        assert "next crossing" not in ins.text and "traffic light" not in ins.text
    held = sample_instructions(500, "heldout", seed=3, heldout_only=True)
    assert all(i.heldout_wording for i in held)
    assert {i.text for i in held}.isdisjoint({i.text for i in train})


def test_generator_rules_and_labels():
    gen = InstructionGenerator("train", 0)
    rng = np.random.default_rng(0)
    simple = 0
    for _ in range(2000):
        d = DecisionContext(C.LEFT, 0, 1, 1, True, "small red roofed house", 7)
        ins = gen.generate([d], rng)
        assert ins.commands == (C.LEFT,) and ins.junction_indices == (0,)
        simple += ins.kind == "simple"
        assert ins.kind in ("simple", "building")
    assert 0.16 < simple / 2000 < 0.24  # thesis: 20% simple
    for _ in range(300):
        d = DecisionContext(C.RIGHT, 2, 3, 2, False, None, None)
        ins = gen.generate([d], rng)
        assert "next" not in ins.text and ins.kind == "ordinal"  # a skipped junction is never "next"
        assert ("second right" in ins.text) or ("third" in ins.text)
        assert "light" not in ins.text
    two = gen.generate(
        [DecisionContext(C.LEFT, 0, 1, 1, False, "gas station", 3), DecisionContext(C.RIGHT, 1, 1, 1, False, None, None)], rng
    )
    assert two.kind == "two_step" and two.commands == (C.LEFT, C.RIGHT) and two.junction_indices == (0, 1)
    assert any(t in two.text for t in g.THEN)


def test_generator_labels_match_the_route_in_a_real_town():
    from sdv_control.episode_instruction import instruct
    from sdv_control.episodes import sample_episode
    from sdv_sim import CameraConfig, EpisodeConfig, SimConfig, TownEnv

    env = TownEnv(SimConfig(camera=CameraConfig(width=400, height=176)))
    try:
        env.reset(options=EpisodeConfig("dense", 1, 0))
        gen = InstructionGenerator("train", 0)
        kinds = set()
        for seed in range(16):
            spec, route = sample_episode(env.town, seed, n_decisions=1 + seed % 2)
            ins = instruct(env, route, spec, gen, np.random.default_rng(seed))
            assert ins.commands == tuple(spec.commands(route))
            assert ins.junction_indices == spec.decisions
            for lid in ins.landmarks:
                assert env.town.buildings[lid].description in ins.text
            kinds.add(ins.kind)
        assert {"building", "two_step"} <= kinds
    finally:
        env.close()


def _seen(i, desc, px, dist, fp=None):
    return Seen(i, desc, px, dist, (0.0, 0.0), fp)


def test_landmark_chooser_picks_closest_and_refuses_ambiguous():
    at = [
        _seen(1, "small red roofed house", 800, 12.0),
        _seen(2, "gas station", 900, 8.0),
        _seen(3, "big grey concrete building", 3000, 20.0),
        _seen(4, "small white garage", 40, 5.0),
    ]
    lm, refused = choose_landmark(at, [])
    assert lm.id == 2  # closest recognisable
    assert any(r[0].id == 4 and "small" in r[1] for r in refused)  # too few pixels
    lm, refused = choose_landmark(at, [[_seen(9, "gas station", 500, 10.0)]])
    assert lm.id == 1 and any(r[0].id == 2 and "ambiguous" in r[1] for r in refused)
    lm, _ = choose_landmark(at[:2], [[_seen(9, "gas station", 500, 10.0), _seen(8, "small red roofed house", 300, 9.0)]])
    assert lm is None  # nothing unambiguous left
    far = [_seen(5, "tall blue glassed building", 5000, 6.0, (100.0, 100.0, 110.0, 110.0))]
    lm, refused = choose_landmark(far, [], junction_xy=(0.0, 0.0))
    assert lm is None and "not at the junction" in refused[0][1]


@pytest.mark.parametrize(
    "bad,reason",
    [
        ("", "empty"),
        ("   \t ", "empty"),
        ("turn " * 65, "at most 64"),
        (b"turn left \xff\xfe", "not valid UTF-8"),
        ("turn\x07 left", "control character"),
        ("xyzzy plugh frobnicate", "no known word"),
        ("turn left at the blue castle", "names no building type"),
    ],
)
def test_bad_instructions_get_a_clear_reason(bad, reason):
    with pytest.raises(InstructionError, match=reason):
        validate(bad, VOCAB)


def test_good_instructions_validate():
    for t in (
        "Take a LEFT at the gas station!",
        "at the light, make a right",
        "turn left at the small grey gallery house, then take the second right",
        "turn right at the red light",
    ):
        assert validate(t, VOCAB)


def test_encoder_shapes_and_checkpoint_round_trip(tmp_path):
    enc = InstructionEncoder(EncoderConfig(len(VOCAB)))
    ids, lengths = batch_ids([["turn", "left"], ["take", "a", "right", "at", "the", "light"]], VOCAB)
    out = enc(ids, lengths)
    assert out.shape == (2, 128)
    assert len([m for m in enc.gru.all_weights]) == 2  # two stacked GRU layers
    p = tmp_path / "enc.pt"
    save(str(p), enc, VOCAB)
    enc2, vocab2, _ = load(str(p))
    assert vocab2 == VOCAB
    assert torch.allclose(enc2(ids, lengths), enc.eval()(ids, lengths))
    torch.save({"something": 1}, tmp_path / "other.pt")
    with pytest.raises(EncoderCheckpointError, match="not an sdv instruction-encoder"):
        load(str(tmp_path / "other.pt"))
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(EncoderCheckpointError, match="cannot read"):
        load(str(tmp_path / "junk.pt"))
    ck = torch.load(p, weights_only=False)
    ck["vocab"] = ck["vocab"] + ["extra"]
    torch.save(ck, tmp_path / "bad_vocab.pt")
    with pytest.raises(EncoderCheckpointError, match="vocabulary has"):
        load(str(tmp_path / "bad_vocab.pt"))


@pytest.mark.parametrize("which", ["shipped", "grammar"])
def test_shipped_encoder_separates_left_from_right(which):
    from sdv_language.classifier import DEFAULT_CHECKPOINT
    from sdv_language.distill import GRAMMAR_CHECKPOINT

    enc, vocab, extra = load(DEFAULT_CHECKPOINT if which == "shipped" else GRAMMAR_CHECKPOINT)
    e = {
        c: embed_text(enc, vocab, t)
        for c, t in (
            ("L", "turn left at the next junction"),
            ("L2", "from the gas station, make a left"),
            ("R", "turn right at the next junction"),
        )
    }
    cos = lambda a, b: float(a @ b / np.linalg.norm(a) / np.linalg.norm(b))  # noqa: E731
    assert cos(e["L"], e["L2"]) > cos(e["L"], e["R"])
    assert cos(e["L"], e["R"]) < 0.5
    if which == "grammar":
        assert extra["training"]["heldout_phrasing_acc"] > 0.9
    else:
        assert extra["distillation"]["figures"]["fidelity"]["heldout_phrasing"]["student"]["acc"] > 0.9
