"""The widened training language and the encoder distilled on it: each class keeps the
decisions, held-out variants never occur in training, the out-of-vocabulary evaluation's
words stay unseen, and the distilled encoder starts as, and stays in the space of, the
encoder the policies were trained with."""

from __future__ import annotations

import collections

import numpy as np
import pytest
import torch

from sdv_language import encoder as enc_mod
from sdv_language.classifier import DEFAULT_CHECKPOINT
from sdv_language.distill import GRAMMAR_CHECKPOINT, check_fidelity, embed_all, student_from, student_vocab
from sdv_language.oov_eval import UNSEEN_FILLERS, UNSEEN_LANDMARKS, UNSEEN_VERBS
from sdv_language.text_dataset import sample_instructions
from sdv_language.tokenizer import Vocabulary
from sdv_language.widening import CLASSES, SINGLE_ONLY, parse_step, sample_widened, widen, widened_words


def test_every_class_says_the_same_decisions_and_names_its_canonical_instruction():
    base = {i.text: i for i in sample_instructions(3000, "train", 5, two_step=0.3)}
    for split in ("train", "heldout"):
        got = sample_widened(700, split, 5)
        kinds = collections.Counter(w.cls for w in got)
        assert set(kinds) == set(CLASSES) and min(kinds.values()) == 100
        for w in got:
            assert w.text != w.canonical or w.cls == "canonical"
            assert w.heldout == (split == "heldout") or w.cls == "canonical"
            if w.cls in SINGLE_ONLY:
                assert len(w.commands) == 1
        # the canonical text is an instruction of the generator, with the same decisions
        sampled = sample_instructions(2100, "train", 5 + (0 if split == "train" else 7919), two_step=0.3)
        by_text = {i.text: i for i in sampled} | base
        for w in got:
            assert by_text[w.canonical].commands == w.commands


def test_held_out_variants_never_occur_in_training():
    train = sample_widened(2800, "train", 0)
    held = sample_widened(2800, "heldout", 0)
    train_variants = {(w.cls, w.variant) for w in train if w.cls != "canonical"}
    held_variants = {(w.cls, w.variant) for w in held if w.cls != "canonical"}
    assert train_variants and held_variants and not train_variants & held_variants
    # words only the held-out variants use never appear in a training text
    train_words = {t for w in train for t in w.text.replace(",", " ").split()}
    for word in ("kindly", "er", "erm", "hmm", "proceed", "soon", "never", "mean", "actually"):
        assert word not in train_words, word
        assert any(word in w.text.replace(",", " ").split() for w in held), word


def test_the_out_of_vocabulary_evaluation_words_stay_unseen():
    words = widened_words() | set(Vocabulary.from_grammar().words)
    for word in UNSEEN_FILLERS + UNSEEN_VERBS + UNSEEN_LANDMARKS:
        assert word not in words, word


@pytest.mark.parametrize(
    "text, cls, split, want",
    [
        ("turn left at the light", "negation", "train", None),
        ("take the second right", "correction", "train", "take the second left"),
        ("from the small red house, make a left", "synonym", "heldout", "from the small red house, "),
    ],
)
def test_widen_one_instruction(text, cls, split, want):
    from sdv_language.generator import Instruction
    from sdv_sim.commands import LowLevelCommand as C

    cmd = C.RIGHT if "right" in text else C.LEFT
    ins = Instruction(text, (cmd,), (0,), "simple", parts=(text,))
    w = widen(ins, cls, split, np.random.default_rng(0))
    assert w is not None and w.canonical == text and w.commands == (cmd,)
    if want:
        assert want in w.text, w.text
    assert parse_step(text, cmd) is not None


def test_the_distilled_encoder_starts_as_the_grammar_encoder():
    """Before any training the student embeds every canonical instruction exactly as the
    teacher does: its new words sit in rows of their own."""
    teacher, tvocab, _ = enc_mod.load(GRAMMAR_CHECKPOINT)
    svocab = student_vocab(tvocab)
    assert svocab.words[: len(tvocab)] == tvocab.words and len(svocab) > len(tvocab)
    student = student_from(teacher, tvocab, svocab)
    texts = [i.text for i in sample_instructions(300, "heldout", 2, two_step=0.3)]
    assert torch.allclose(embed_all(student, svocab, texts), embed_all(teacher, tvocab, texts), atol=1e-6)
    assert not student.embed.weight.requires_grad


def test_the_shipped_encoder_stays_in_the_space_the_policies_were_trained_in():
    import glob

    teacher, tvocab, _ = enc_mod.load(GRAMMAR_CHECKPOINT)
    student, svocab, extra = enc_mod.load(DEFAULT_CHECKPOINT)
    assert extra["embedding_space"] == enc_mod.identity(teacher, tvocab)
    assert enc_mod.identity(student, svocab) == extra["embedding_space"] != enc_mod.fingerprint(student, svocab)
    assert check_fidelity(extra["distillation"]["figures"]) is None
    # every policy that reads embeddings was trained in that space
    for path in glob.glob("sdv_control/policy/checkpoints/*.pt"):
        ck = torch.load(path, map_location="cpu", weights_only=False)
        if isinstance(ck, dict) and ck.get("encoder_identity"):
            assert ck["encoder_identity"] == extra["embedding_space"], path
    # measured again here on instructions the card's figures did not use
    texts = [i.text for i in sample_instructions(400, "train", 99, two_step=0.3)]
    cos = torch.nn.functional.cosine_similarity(embed_all(student, svocab, texts), embed_all(teacher, tvocab, texts))
    assert float(cos.mean()) >= 0.98 and float(torch.quantile(cos, 0.05)) >= 0.95


def test_a_student_that_left_the_space_is_not_saved():
    good = {"student": {"cos_mean": 0.995, "cos_p5": 0.98, "agree": 1.0}}
    bad = {"student": {"cos_mean": 0.93, "cos_p5": 0.7, "agree": 0.97}}
    assert check_fidelity({"fidelity": {"train_phrasing": good, "heldout_phrasing": good}}) is None
    why = check_fidelity({"fidelity": {"train_phrasing": good, "heldout_phrasing": bad}})
    assert why is not None and "heldout phrasing" in why and "not saved" in why


def test_a_checkpoint_with_a_malformed_embedding_space_is_refused(tmp_path):
    teacher, tvocab, extra = enc_mod.load(GRAMMAR_CHECKPOINT)
    path = str(tmp_path / "bad.pt")
    enc_mod.save(path, teacher, tvocab, {**extra, "embedding_space": "not-an-id"})
    with pytest.raises(enc_mod.EncoderCheckpointError, match="embedding_space"):
        enc_mod.load(path)


def test_the_shipped_encoder_reads_negations_and_corrections_without_the_gate():
    """With the gate off (`understand:=false`) the encoder reads the text itself: the
    grammar encoder guesses at a negation or a correction, the distilled one does not."""
    from sdv_language.distill import head_from

    teacher, tvocab, textra = enc_mod.load(GRAMMAR_CHECKPOINT)
    student, svocab, _ = enc_mod.load(DEFAULT_CHECKPOINT)
    head = head_from(textra)
    items = sample_widened(400, "train", 77, classes=("negation", "correction"))
    want = head(embed_all(teacher, tvocab, [w.canonical for w in items])).argmax(1)
    got_s = head(embed_all(student, svocab, [w.text for w in items])).argmax(1)
    got_t = head(embed_all(teacher, tvocab, [w.text for w in items])).argmax(1)
    assert float((got_s == want).float().mean()) >= 0.99
    assert float((got_t == want).float().mean()) <= 0.7
