"""Signed operator instructions: the car takes instructions only from its operator.

Why this exists: the Fast DDS in the PyPI wheels is built without its DDS-Security
plugins (creating a node with ROS_SECURITY_ENABLE=true fails with "This Fast DDS version
doesn't have the security libraries"; README, Hardening), so nothing at the transport
stops a process on the domain from publishing `instruction/text`. Instead the operator
signs each instruction with an Ed25519 key, and the instruction_encoder, given the
operator's public key, puts in force only text whose signature verifies, refusing
unsigned, forged and replayed messages with a reason.

Wire format: the std_msgs/String on instruction/text carries a JSON envelope,

    {"sdv_signed": 1, "text": "...", "t_ns": <unix time, ns>, "key": "<key id>", "sig": "<base64>"}

signed over `CONTEXT | t_ns (8 bytes, big endian) | text (UTF-8)`. Replays are refused
twice over: a signature older (or further in the future) than the window is stale, and
within the window a message is taken only if it is newer than the last one accepted, so
the same message, re-sent, is refused. The window is what a restarted encoder, which has
forgotten its last accepted time, leaves open.

Pure: no rclpy; `cryptography` is imported where keys are made or read.
"""

from __future__ import annotations

import base64
import hashlib
import json
import os
import time
from dataclasses import dataclass

CONTEXT = b"sdv-instruction-v1\x00"
ENVELOPE_TAG = "sdv_signed"
PRIVATE_NAME, PUBLIC_NAME = "operator.key", "operator.pub"


class AuthenticationError(ValueError):
    """An instruction that is not the operator's: unsigned, forged, stale or replayed."""


def _serialization():
    from cryptography.hazmat.primitives import serialization

    return serialization


def key_id(public_key) -> str:
    """A short fingerprint of a public key (sha256 of its raw bytes, 16 hex digits)."""
    s = _serialization()
    raw = public_key.public_bytes(s.Encoding.Raw, s.PublicFormat.Raw)
    return hashlib.sha256(raw).hexdigest()[:16]


def generate_keypair(directory: str, overwrite: bool = False) -> tuple[str, str]:
    """Write operator.key (PKCS8 PEM, mode 0600) and operator.pub (PEM) into directory."""
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

    s = _serialization()
    os.makedirs(directory, exist_ok=True)
    priv_path, pub_path = os.path.join(directory, PRIVATE_NAME), os.path.join(directory, PUBLIC_NAME)
    if not overwrite and (os.path.exists(priv_path) or os.path.exists(pub_path)):
        raise FileExistsError(f"{directory} already holds an operator key (use --force to replace it)")
    key = Ed25519PrivateKey.generate()
    pem = key.private_bytes(s.Encoding.PEM, s.PrivateFormat.PKCS8, s.NoEncryption())
    fd = os.open(priv_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(pem)
    os.chmod(priv_path, 0o600)
    with open(pub_path, "wb") as f:
        f.write(key.public_key().public_bytes(s.Encoding.PEM, s.PublicFormat.SubjectPublicKeyInfo))
    return priv_path, pub_path


def _resolve(path: str, name: str) -> str:
    return os.path.join(path, name) if os.path.isdir(path) else path


def load_private_key(path: str):
    """The operator's signing key from operator.key (or a directory holding it)."""
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

    path = _resolve(path, PRIVATE_NAME)
    try:
        with open(path, "rb") as f:
            key = _serialization().load_pem_private_key(f.read(), password=None)
    except (OSError, ValueError, TypeError) as exc:
        raise AuthenticationError(f"cannot read the operator's signing key {path}: {exc}") from None
    if not isinstance(key, Ed25519PrivateKey):
        raise AuthenticationError(f"{path} is not an Ed25519 private key")
    return key


def load_public_key(path: str):
    """The operator's public key from operator.pub (or a directory holding it)."""
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey

    path = _resolve(path, PUBLIC_NAME)
    try:
        with open(path, "rb") as f:
            key = _serialization().load_pem_public_key(f.read())
    except (OSError, ValueError, TypeError) as exc:
        raise AuthenticationError(f"cannot read the operator's public key {path}: {exc}") from None
    if not isinstance(key, Ed25519PublicKey):
        raise AuthenticationError(f"{path} is not an Ed25519 public key")
    return key


def _message(t_ns: int, text: str) -> bytes:
    return CONTEXT + int(t_ns).to_bytes(8, "big", signed=False) + text.encode("utf-8")


def sign(text: str, private_key, t_ns: int | None = None) -> str:
    """The envelope to publish on instruction/text for `text`, signed now (or at t_ns)."""
    t_ns = time.time_ns() if t_ns is None else int(t_ns)
    sig = private_key.sign(_message(t_ns, text))
    return json.dumps(
        {
            ENVELOPE_TAG: 1,
            "text": text,
            "t_ns": t_ns,
            "key": key_id(private_key.public_key()),
            "sig": base64.b64encode(sig).decode("ascii"),
        },
        ensure_ascii=False,
    )


@dataclass
class Envelope:
    text: str
    t_ns: int
    key: str
    sig: bytes


def parse_envelope(payload: bytes | str) -> Envelope | None:
    """The signed envelope in a payload, None when the payload is plain text; a payload
    that claims to be an envelope but is malformed raises AuthenticationError."""
    if isinstance(payload, bytes):
        try:
            payload = payload.decode("utf-8")
        except UnicodeDecodeError:
            return None
    s = payload.lstrip()
    if not s.startswith("{") or ENVELOPE_TAG not in s:
        return None
    try:
        d = json.loads(s)
    except (ValueError, RecursionError):  # a deeply nested one raised RecursionError (issue 37)
        raise AuthenticationError("malformed signed instruction (not JSON)") from None
    if not isinstance(d, dict) or d.get(ENVELOPE_TAG) != 1:
        raise AuthenticationError("malformed signed instruction (unknown envelope version)")
    text, t_ns, kid, sig = d.get("text"), d.get("t_ns"), d.get("key", ""), d.get("sig")
    if (
        not isinstance(text, str)
        or isinstance(t_ns, bool)
        or not isinstance(t_ns, int)
        or not isinstance(sig, str)
        or not isinstance(kid, str)
        or not 0 <= t_ns < 2**64
    ):
        raise AuthenticationError("malformed signed instruction (text, t_ns or sig missing or of the wrong type)")
    try:
        raw = base64.b64decode(sig, validate=True)
    except ValueError:
        raise AuthenticationError("malformed signed instruction (signature is not base64)") from None
    return Envelope(text, t_ns, kid, raw)


class InstructionVerifier:
    """Verifies envelopes against the operator's public key and refuses replays."""

    def __init__(self, public_key, window_s: float = 30.0):
        if not window_s > 0:
            raise ValueError("the replay window must be positive")
        self.public_key = public_key
        self.key = key_id(public_key)
        self.window_ns = int(window_s * 1e9)
        self.last_t_ns: int | None = None

    def verify(self, payload: bytes | str, now_ns: int | None = None) -> str:
        """The operator's text in payload, or AuthenticationError with the reason."""
        from cryptography.exceptions import InvalidSignature

        env = parse_envelope(payload)
        if env is None:
            raise AuthenticationError(
                "unsigned instruction refused: this car takes only instructions signed with its operator's key (sdv-say --key)"
            )
        try:
            self.public_key.verify(env.sig, _message(env.t_ns, env.text))
        except InvalidSignature:
            who = f" (signed by key {env.key}, the operator's is {self.key})" if env.key and env.key != self.key else ""
            raise AuthenticationError(
                f"forged instruction refused: the signature does not verify against the operator's key{who}"
            ) from None
        now_ns = time.time_ns() if now_ns is None else now_ns
        age = (now_ns - env.t_ns) / 1e9
        if abs(now_ns - env.t_ns) > self.window_ns:
            raise AuthenticationError(
                f"stale instruction refused: signed {age:.1f} s from now, outside the "
                f"{self.window_ns / 1e9:g} s window (a replay, or the clocks disagree)"
            )
        if self.last_t_ns is not None and env.t_ns <= self.last_t_ns:
            raise AuthenticationError("replayed instruction refused: not newer than the last one accepted")
        self.last_t_ns = env.t_ns
        return env.text


def unwrap_unverified(payload: bytes) -> bytes:
    """The text of a signed envelope when the encoder does not check signatures (so an
    operator who always signs can talk to a car in either mode); plain text unchanged."""
    try:
        env = parse_envelope(payload)
    except AuthenticationError:
        return payload
    return payload if env is None else env.text.encode("utf-8")
