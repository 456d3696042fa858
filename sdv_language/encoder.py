"""The NLP block of ModelV2: word vectors, two stacked GRU layers, a 128-d embedding.

The policy trains it end to end and ships it inside its checkpoint; `save` / `load`
keep the vocabulary with the weights, so a checkpoint can never be read with another
vocabulary by accident.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn
from torch.nn.utils.rnn import pack_padded_sequence

from .tokenizer import Vocabulary, validate

EMBEDDING_DIM = 128


@dataclass(frozen=True)
class EncoderConfig:
    vocab_size: int
    word_dim: int = 64
    hidden: int = 128
    layers: int = 2
    dropout: float = 0.1
    out_dim: int = EMBEDDING_DIM
    vectors: str = "random"  # random | minilm | glove:<path>
    freeze_vectors: bool = False


class InstructionEncoder(nn.Module):
    def __init__(self, cfg: EncoderConfig, vectors: np.ndarray | None = None):
        super().__init__()
        self.cfg = cfg
        self.embed = nn.Embedding(cfg.vocab_size, cfg.word_dim, padding_idx=0)
        if vectors is not None:
            if vectors.shape != (cfg.vocab_size, cfg.word_dim):
                raise ValueError(f"word vectors {vectors.shape} do not fit ({cfg.vocab_size}, {cfg.word_dim})")
            self.embed.weight.data.copy_(torch.from_numpy(vectors))
        self.embed.weight.requires_grad_(not cfg.freeze_vectors)
        self.gru = nn.GRU(
            cfg.word_dim, cfg.hidden, num_layers=cfg.layers, batch_first=True, dropout=cfg.dropout if cfg.layers > 1 else 0.0
        )
        self.proj = nn.Linear(cfg.hidden, cfg.out_dim)
        self.embedding_space: str | None = None  # set by `load` for a distilled encoder

    def forward(self, ids: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        """ids (B, T) padded with 0, lengths (B,) -> (B, 128)."""
        x = self.embed(ids)
        packed = pack_padded_sequence(x, lengths.cpu().clamp(min=1), batch_first=True, enforce_sorted=False)
        _, h = self.gru(packed)
        return torch.tanh(self.proj(h[-1]))


def batch_ids(token_lists: list[list[str]], vocab: Vocabulary) -> tuple[torch.Tensor, torch.Tensor]:
    ids = [vocab.encode(t) or [1] for t in token_lists]
    lengths = torch.tensor([len(i) for i in ids])
    out = torch.zeros(len(ids), int(lengths.max()), dtype=torch.long)
    for k, i in enumerate(ids):
        out[k, : len(i)] = torch.tensor(i)
    return out, lengths


class EncoderCheckpointError(ValueError):
    pass


def save(path: str, encoder: InstructionEncoder, vocab: Vocabulary, extra: dict | None = None) -> None:
    torch.save(
        {
            "format": "sdv-instruction-encoder/1",
            "config": asdict(encoder.cfg),
            "vocab": vocab.words,
            "state_dict": encoder.state_dict(),
            "extra": extra or {},
        },
        path,
    )


def load(path: str, map_location: str = "cpu") -> tuple[InstructionEncoder, Vocabulary, dict]:
    try:
        ck = torch.load(path, map_location=map_location, weights_only=True)  # a crafted file cannot run code
    except Exception as exc:  # noqa: BLE001 - torch raises many kinds on bad files
        raise EncoderCheckpointError(f"cannot read encoder checkpoint {path}: {exc}") from None
    if not isinstance(ck, dict) or ck.get("format") != "sdv-instruction-encoder/1":
        raise EncoderCheckpointError(f"{path} is not an sdv instruction-encoder checkpoint")
    vocab = Vocabulary(list(ck["vocab"]))
    cfg = EncoderConfig(**ck["config"])
    if cfg.vocab_size != len(vocab):
        raise EncoderCheckpointError(f"{path}: config says {cfg.vocab_size} words, vocabulary has {len(vocab)}")
    enc = InstructionEncoder(cfg)
    try:
        enc.load_state_dict(ck["state_dict"])
    except RuntimeError as exc:
        raise EncoderCheckpointError(f"{path}: weights do not fit the encoder: {str(exc).splitlines()[0]}") from None
    enc.eval()
    extra = ck.get("extra", {})
    space = extra.get("embedding_space") if isinstance(extra, dict) else None
    if space is not None and not (isinstance(space, str) and len(space) == 16):
        raise EncoderCheckpointError(f"{path}: embedding_space {space!r} is not an encoder identity")
    enc.embedding_space = space
    return enc, vocab, extra


@torch.no_grad()
def embed_text(encoder: InstructionEncoder, vocab: Vocabulary, text: str | bytes) -> np.ndarray:
    """Validated text to its 128-d embedding (raises InstructionError on bad text)."""
    tokens = validate(text, vocab)
    ids, lengths = batch_ids([tokens], vocab)
    return encoder(ids, lengths)[0].numpy()


def identity(encoder: InstructionEncoder, vocab: Vocabulary) -> str:
    """What an embedding means: the encoder's fingerprint, or for an encoder distilled
    into another's embedding space (`distill.py`, which saves it only after measuring
    that it stays there), that encoder's identity.

    The encoder node announces it with every embedding and a policy stores the one it was
    trained with, so an embedding from another encoder is refused instead of being read
    as if it meant the same thing. Re-saving a checkpoint does not change it."""
    return encoder.embedding_space or fingerprint(encoder, vocab)


def fingerprint(encoder: InstructionEncoder, vocab: Vocabulary) -> str:
    """A short fingerprint of the vocabulary and the weights."""
    import hashlib

    h = hashlib.sha256("\n".join(vocab.words).encode())
    for k, v in sorted(encoder.state_dict().items()):
        h.update(k.encode())
        h.update(v.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:16]
