"""The learned understanding model (issue 32): the reading's canonical words are what the
plan and the landmark decisions read, the generated corpus keeps its splits apart, the
judge's decisions follow its threshold, and the shipped checkpoint reads what it must."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sdv_language.learned_gate import UNSURE, from_reading
from sdv_language.reading import ATTRIBUTES, REASONS, Landmark, Reading, Step
from sdv_language.understanding_corpus import RESERVED, Picker, corpus, reserved


def _random_reading(rng: np.random.Generator) -> Reading:
    steps = []
    for _ in range(1 + int(rng.integers(2))):
        action = ("LEFT", "RIGHT", "STRAIGHT")[int(rng.integers(3))]
        place = ("next", "light", "junction", "side", "landmark")[int(rng.integers(5))]
        if place == "side" and action == "STRAIGHT":
            place = "junction"
        count = 1 + int(rng.integers(3)) if place in ("junction", "side") else 1
        landmark = None
        if place == "landmark":
            kind = ATTRIBUTES["type"][1 + int(rng.integers(4))]
            if kind == "gas station":
                landmark = Landmark(type=kind)
            else:
                pick = lambda name: ATTRIBUTES[name][1 + int(rng.integers(len(ATTRIBUTES[name]) - 1))]  # noqa: E731
                texture = pick("texture") if rng.random() < 0.5 else ""
                landmark = Landmark(pick("size"), pick("color"), texture, kind)
        steps.append(Step(action, place, count, landmark))
    return Reading("instruction", tuple(steps))


def test_the_canonical_words_are_what_the_plan_and_the_landmark_decisions_read():
    """Every reading rendered in the grammar's words comes back, through the hand-written
    readers the policies use (plan.instruction_plan, the landmark reader's
    parse_description), as the same directions, counts and buildings."""
    from sdv_control.policy.readers.landmark import parse_description
    from sdv_language.plan import STEP_DIM, instruction_plan, split_steps
    from sdv_language.tokenizer import normalize

    rng = np.random.default_rng(3)
    for _ in range(400):
        r = _random_reading(rng)
        text = r.canonical_text()
        assert normalize(text) == text
        plan = instruction_plan(text)
        parts = split_steps(text)
        assert len(parts) == len(r.steps) and plan[-1] == (len(r.steps) > 1), text
        for k, s in enumerate(r.steps):
            f = plan[k * STEP_DIM : (k + 1) * STEP_DIM]
            assert f[:3].argmax() == ("LEFT", "RIGHT", "STRAIGHT").index(s.action) and f[:3].sum() == 1, text
            if s.place == "side":
                assert f[6 + s.count - 1] == 1, text
            elif s.place == "junction":
                assert f[3 + s.count - 1] == 1, text
            elif s.place == "landmark":
                assert f[9] == 1 and parse_description(parts[k]) == s.landmark.words(), text
            else:
                assert f[3] == 1, text


def test_the_corpus_is_deterministic_keeps_its_splits_apart_and_never_says_the_reserved_wording():
    a, b = corpus(400, "train", 0), corpus(400, "train", 0)
    assert [t for t, _, _ in a] == [t for t, _, _ in b]
    assert not any(h for _, _, h in a)  # the training split never uses validation wording
    val = corpus(400, "val", 0)
    assert sum(h for _, _, h in val) > 200
    assert corpus(50, "val", 0, stream=1)[0][0] != val[0][0]
    for text, r, _ in a + val:
        assert not reserved(text), text
        if r.kind == "instruction":
            assert 1 <= len(r.steps) <= 3
    kinds = {r.kind for _, r, _ in a}
    assert kinds >= {"instruction", "stop", "wait", "resume", "cancel", "negation", "impossible", "not_english"}
    assert RESERVED.search("then hang a left at the next crossing")
    with pytest.raises(ValueError, match="unknown split"):
        corpus(1, "test")


def test_a_list_never_gives_all_its_words_to_validation():
    rng = np.random.default_rng(0)
    train, val = Picker("train", 0, rng), Picker("val", 0, rng)
    for options in (("a",), ("a", "b"), tuple("abcdefghij")):
        seen = {train(options) for _ in range(200)}
        assert seen and len({val(options) for _ in range(200)} | seen) >= len(seen)


def test_the_judge_acts_only_on_a_reading_it_is_sure_of():
    left = Reading("instruction", (Step("LEFT"),), confidence=0.99)
    u = from_reading(left, 0.9, "hang left up here")
    assert u.understood and u.text == "turn left at the next junction" and u.decisions == ["LEFT"]
    assert u.extra["reading"] == "LEFT@next" and u.extra["heard"] == "hang left up here"
    unsure = from_reading(Reading("instruction", (Step("LEFT"),), confidence=0.5), 0.9)
    assert not unsure.understood and "did you mean 'turn left at the next junction'" in unsure.reason
    assert unsure.extra["ask"] == "turn left at the next junction"
    # stopping is the safe action: a doubtful stop is obeyed; a doubtful go-on is not
    assert from_reading(Reading("stop", confidence=0.3), 0.9).intent == "stop"
    assert from_reading(Reading("resume", confidence=0.3), 0.9).intent is None
    assert from_reading(Reading("cancel", confidence=0.95), 0.9).intent == "cancel"
    neg = from_reading(Reading("negation", negated=("LEFT",), confidence=0.95), 0.9)
    assert not neg.understood and neg.negated == ["LEFT"]
    assert from_reading(Reading("not_english", confidence=0.95), 0.9).reason == REASONS["not_english"]
    assert from_reading(Reading("impossible", confidence=0.2), 0.9).reason == UNSURE


def test_a_reading_is_checked():
    with pytest.raises(ValueError, match="unknown reading kind"):
        Reading("fly")
    with pytest.raises(ValueError, match="has steps"):
        Reading("stop", (Step("LEFT"),))


# ---------------------------------------------------------------- the shipped checkpoint
@pytest.fixture(scope="module")
def understander():
    from sdv_language.understanding_model import load

    torch.set_num_threads(1)
    return load()


@pytest.mark.parametrize(
    "text, want",
    [
        ("turn left at the next junction", "LEFT@next"),
        ("take the second right", "RIGHT@side:2"),
        ("go straight at the light, then turn right at the third junction", "STRAIGHT@light ; RIGHT@junction:3"),
        ("turn right at the small grey gallery house", "RIGHT@landmark"),
        ("stop", "intent:stop"),
        ("pull over", "intent:stop"),
        ("go on", "intent:resume"),
        ("forget it", "intent:cancel"),
        ("do a u-turn", "refuse:impossible"),
        ("biegen sie an der nächsten kreuzung links ab", "refuse:not_english"),
    ],
)
def test_the_shipped_model_reads_the_plain_cases(understander, text, want):
    r = understander.read(text)
    assert r.notation() == want, (text, r)


def test_the_shipped_model_reads_a_building_in_the_towns_words(understander):
    r = understander.read("turn right at the small grey gallery house")
    assert r.steps[0].landmark == Landmark("small", "grey", "gallery", "house")
    assert r.canonical_text() == "turn right at the small grey gallery house"


def test_the_phrasing_suites_held_out_wording_is_never_misread(understander):
    """The grammar's held-out phrasing (what the benchmark's phrasing suite says in its
    held-out row) is never in the learned corpus; the learned judge reads it, and what it
    takes it takes with the decisions meant."""
    from sdv_language.learned_gate import judge
    from sdv_language.text_dataset import sample_instructions

    right = 0
    sample = sample_instructions(150, "heldout", 5, two_step=0.3)
    for ins in sample:
        u = judge(ins.text, understander)
        if u.understood:
            assert u.decisions == [c.name for c in ins.commands], (ins.text, u.extra)
            right += 1
    assert right >= 0.4 * len(sample)  # the rest is asked back (below the threshold): docs/language.md


def test_a_checkpoint_of_another_kind_or_other_weights_is_refused_in_one_line(tmp_path):
    from sdv_language.understanding_model import DEFAULT_CHECKPOINT, UnderstandingError, load

    bad = tmp_path / "bad.pt"
    torch.save({"kind": "sdv-instruction-encoder"}, bad)
    with pytest.raises(UnderstandingError, match="not an understanding checkpoint"):
        load(bad)
    ck = torch.load(DEFAULT_CHECKPOINT, weights_only=True)
    ck["fingerprint"] = "0-0"
    other = tmp_path / "other.pt"
    torch.save(ck, other)
    with pytest.raises(UnderstandingError, match="other MiniLM weights"):
        load(other)
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(UnderstandingError, match="cannot read"):
        load(tmp_path / "junk.pt")


def test_only_a_bare_yes_or_no_answers_a_question():
    from sdv_language.learned_gate import confirmation

    assert confirmation("Yes.") is True and confirmation("yeah") is True and confirmation("that's right!") is True
    assert confirmation("no") is False and confirmation("Nope") is False
    # "right" is a way, never a yes; anything more than a bare answer is judged as usual
    assert confirmation("right") is None and confirmation("yes, turn left") is None and confirmation(b"\xff") is None
    offer = from_reading(Reading("instruction", (Step("RIGHT", "side", 2),), confidence=0.5), 0.9)
    assert offer.offer is not None and offer.offer.understood and offer.offer.text == "take the second right"
