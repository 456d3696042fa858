"""The learned understanding model: all-MiniLM-L6-v2's token states, its top layers
fine-tuned, and slot heads that read a sentence into a `reading.Reading`.

Why this shape: the passenger's words are open (any verb for a turn, any way of naming a
place, typos, corrections), the plan the car needs is small and closed (a kind, up to three
steps of action / place / count / landmark attributes). A pre-trained sentence encoder
brings the open side; one learned query per step attends over its token states and picks
each slot from a closed list, so nothing outside what the towns and the car can do can
come out. Only the top `TRAINED_LAYERS` layers and the heads are trained (two cores): the
checkpoint stores those, and the rest is the package's weights, checked by fingerprint.

Confidence is the product of the probabilities of every slot the reading uses (the kind,
each step's action, place, count and attributes, and that no further step follows); below
the threshold chosen on the validation split the encoder node asks back instead of acting.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

from .minilm import HIDDEN, LAYERS, MiniLM, WordPiece, model_dir, package_fingerprint
from .reading import ACTIONS, ATTRIBUTES, COUNTS, KINDS, MAX_STEPS, PLACES, Landmark, Reading, Step

KIND = "sdv-understanding"
VERSION = 1
TRAINED_LAYERS = 2
DEFAULT_CHECKPOINT = Path(__file__).resolve().parent / "checkpoints" / "understanding.pt"
SLOTS: dict[str, int] = {
    "action": len(ACTIONS),
    "place": len(PLACES),
    "count": len(COUNTS),
    **{name: len(v) for name, v in ATTRIBUTES.items()},
}


class UnderstandingError(RuntimeError):
    """A checkpoint that is not an understanding model, or one built on other weights."""


class UnderstandingModel(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.encoder = MiniLM()
        self.queries = nn.Parameter(torch.randn(MAX_STEPS, HIDDEN) * 0.02)
        self.attend = nn.MultiheadAttention(HIDDEN, 6, batch_first=True)
        self.step = nn.Sequential(nn.LayerNorm(HIDDEN), nn.Linear(HIDDEN, HIDDEN), nn.GELU())
        self.kind = nn.Sequential(nn.Linear(HIDDEN, HIDDEN), nn.GELU(), nn.Linear(HIDDEN, len(KINDS)))
        self.slots = nn.ModuleDict({f"slot_{name}": nn.Linear(HIDDEN, n) for name, n in SLOTS.items()})

    def bottom(self, ids: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """The frozen layers' token states (B, T, HIDDEN)."""
        enc = self.encoder
        T = ids.shape[1]
        x = enc.ln(enc.word(ids) + enc.pos(torch.arange(T))[None] + enc.segment(torch.zeros_like(ids)))
        bias = (1.0 - mask)[:, None, None, :] * -1e4
        for layer in enc.layers[: LAYERS - TRAINED_LAYERS]:
            x = layer(x, bias)
        return x

    def top(self, x: torch.Tensor, mask: torch.Tensor) -> dict[str, torch.Tensor]:
        """Logits: 'kind' (B, K) and each slot (B, MAX_STEPS, n)."""
        bias = (1.0 - mask)[:, None, None, :] * -1e4
        for layer in self.encoder.layers[LAYERS - TRAINED_LAYERS :]:
            x = layer(x, bias)
        m = mask.unsqueeze(-1)
        pooled = (x * m).sum(1) / m.sum(1).clamp(min=1.0)
        q = self.queries[None].expand(x.shape[0], -1, -1)
        steps, _ = self.attend(q, x, x, key_padding_mask=mask < 0.5)
        steps = self.step(steps + pooled[:, None])
        out = {"kind": self.kind(torch.cat([x[:, 0:1], pooled[:, None]], 1).mean(1))}
        out.update({name: self.slots[f"slot_{name}"](steps) for name in SLOTS})
        return out

    def forward(self, ids: torch.Tensor, mask: torch.Tensor) -> dict[str, torch.Tensor]:
        return self.top(self.bottom(ids, mask), mask)

    def trained_state(self) -> dict[str, torch.Tensor]:
        """What a checkpoint stores: the trained layers and the heads (the rest is the package's)."""
        keep = {f"encoder.layers.{i}." for i in range(LAYERS - TRAINED_LAYERS, LAYERS)}
        return {k: v for k, v in self.state_dict().items() if not k.startswith("encoder.") or any(k.startswith(p) for p in keep)}


@dataclass
class Understander:
    """Text -> Reading with the shipped (or a given) checkpoint; one sentence at a time."""

    model: UnderstandingModel
    tokenizer: WordPiece
    threshold: float
    card: dict

    @torch.no_grad()
    def read(self, text: str) -> Reading:
        return self.read_many([text])[0]

    @torch.no_grad()
    def read_many(self, texts: list[str]) -> list[Reading]:
        ids, mask = self.tokenizer.batch(texts)
        out = self.model(ids, mask)
        return [decode({k: v[i] for k, v in out.items()}) for i in range(len(texts))]


def decode(logits: dict[str, torch.Tensor]) -> Reading:
    """One sentence's logits -> its Reading, with the confidence of every slot it uses."""
    probs = {k: torch.softmax(v.float(), -1) for k, v in logits.items()}
    kp, ki = probs["kind"].max(-1)
    kind = KINDS[int(ki)]
    detail = {"kind": round(float(kp), 4)}
    conf = float(kp)
    if kind == "negation":
        ap, ai = probs["action"][0].max(-1)
        conf *= float(ap)
        detail["action0"] = round(float(ap), 4)
        way = ACTIONS[int(ai)]
        if way == "NONE":
            return Reading("ambiguous", confidence=conf * 0.5, detail=detail)
        return Reading("negation", negated=(way,), confidence=conf, detail=detail)
    if kind != "instruction":
        return Reading(kind, confidence=conf, detail=detail)
    steps = []
    for i in range(MAX_STEPS):
        ap, ai = probs["action"][i].max(-1)
        conf *= float(ap)
        detail[f"action{i}"] = round(float(ap), 4)
        action = ACTIONS[int(ai)]
        if action == "NONE":
            break
        pp, pi = probs["place"][i].max(-1)
        place = PLACES[int(pi)]
        conf *= float(pp)
        detail[f"place{i}"] = round(float(pp), 4)
        count, landmark = 1, None
        if place in ("junction", "side"):
            cp, ci = probs["count"][i].max(-1)
            conf *= float(cp)
            detail[f"count{i}"] = round(float(cp), 4)
            count = COUNTS[int(ci)]
            if place == "side" and action == "STRAIGHT":
                place = "junction"
        if place == "landmark":
            words = {}
            for name, vocab in ATTRIBUTES.items():
                ap_, ai_ = probs[name][i].max(-1)
                conf *= float(ap_)
                detail[f"{name}{i}"] = round(float(ap_), 4)
                words[name] = vocab[int(ai_)]
            landmark = Landmark(**words)
            if landmark.type == "gas station":
                landmark = Landmark(type="gas station")
        steps.append(Step(action, place, count, landmark))
    if not steps:
        return Reading("ambiguous", confidence=conf * 0.5, detail=detail)
    return Reading("instruction", tuple(steps), confidence=conf, detail=detail)


def save(path: str | os.PathLike, model: UnderstandingModel, threshold: float, card: dict) -> None:
    state = {k: v.half() for k, v in model.trained_state().items()}
    torch.save(
        {
            "kind": KIND,
            "version": VERSION,
            "fingerprint": package_fingerprint(),
            "threshold": threshold,
            "card": card,
            "state": state,
        },
        path,
    )


def load(path: str | os.PathLike = DEFAULT_CHECKPOINT) -> Understander:
    """The understander of a checkpoint; UnderstandingError naming what is wrong with one
    that is not an understanding model or was trained on other MiniLM weights."""
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 (any unreadable file is one error to the operator)
        raise UnderstandingError(f"cannot read understanding checkpoint {path}: {exc}") from exc
    if not isinstance(ck, dict) or ck.get("kind") != KIND:
        raise UnderstandingError(
            f"{path} is not an understanding checkpoint (kind {ck.get('kind') if isinstance(ck, dict) else None!r})"
        )
    if ck.get("version") != VERSION:
        raise UnderstandingError(f"{path}: understanding checkpoint version {ck.get('version')}, this code reads {VERSION}")
    if ck.get("fingerprint") != package_fingerprint():
        raise UnderstandingError(f"{path} was trained on other MiniLM weights than the installed package's")
    model = UnderstandingModel()
    model.encoder.load_package_weights(os.path.join(model_dir(), "model.safetensors"))
    missing = model.load_state_dict({k: v.float() for k, v in ck["state"].items()}, strict=False)
    if missing.unexpected_keys or any(not k.startswith("encoder.") for k in missing.missing_keys):
        raise UnderstandingError(
            f"{path}: the heads do not fit this model ({missing.unexpected_keys[:3]} {missing.missing_keys[:3]})"
        )
    model.eval()
    return Understander(
        model, WordPiece(os.path.join(model_dir(), "vocab.txt")), float(ck["threshold"]), dict(ck.get("card", {}))
    )
