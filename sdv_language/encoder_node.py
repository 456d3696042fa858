"""Node `instruction_encoder`: instruction text in, 128-d embedding out (latched).

Subscribes raw to instruction/text so that even bytes that are not UTF-8 reach the
validator and get a clear reason instead of failing inside deserialisation. On bad
input it publishes the reason on instruction/status, logs it, and leaves the previous
instruction (embedding and normalised text) in force.

Control intents said on their own ("stop", "wait", "go on", "cancel") and a bare negation
that contradicts the instruction in force ("don't turn left") go out on instruction/intent
(std_msgs/String JSON `{"intent", "instruction", "seq"}`, latched) for the policy to obey;
every status on instruction/status says in one sentence what is in force now and what the
car will do next (`says`, `in_force`; sdv_language.dialogue).

Authenticated mode (`operator_public_key` set): only instructions signed with the
operator's Ed25519 key are put in force (sdv_language.authentication); unsigned, forged,
stale and replayed ones are answered on instruction/status with the reason.
"""

from __future__ import annotations

import json
import struct
import time

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from sdv_interfaces.msg import InstructionEmbedding, InstructionIntent
from std_msgs.msg import String

from sdv_base.node_main import ranged, run_node
from sdv_base.ros_graph import LATCHED, RELIABLE, latched

from .authentication import AuthenticationError, InstructionVerifier, load_public_key, unwrap_unverified
from .classifier import DEFAULT_CHECKPOINT
from .dialogue import Dialogue
from .encoder import EncoderCheckpointError, embed_text, fingerprint, identity, load
from .learned_gate import OFFER_S, confirmation, judge
from .tokenizer import InstructionError, normalize
from .understanding import Understanding, understand
from .understanding_model import DEFAULT_CHECKPOINT as UNDERSTANDING_CHECKPOINT
from .understanding_model import UnderstandingError
from .understanding_model import load as load_understander

TEXT_QOS = latched(100)  # instruction/text in: every queued instruction of a late start
REPEAT_S = 10.0  # the same message again within this long is answered again, not acted on twice


def message_id(payload: bytes) -> str:
    """The id of an instruction message in the answers: its payload's SHA-256, 16 hex
    digits (what sdv-say computes for what it sent)."""
    import hashlib

    return hashlib.sha256(bytes(payload)).hexdigest()[:16]


def string_from_cdr(raw: bytes) -> bytes:
    """The payload bytes of a serialized std_msgs/String (CDR: 4-byte encapsulation,
    uint32 length including the NUL, bytes, NUL), without decoding them."""
    if len(raw) < 8:
        raise InstructionError("instruction message is truncated")
    little = raw[1] == 1
    (n,) = struct.unpack("<I" if little else ">I", raw[4:8])
    data = raw[8 : 8 + n]
    if len(data) != n:
        raise InstructionError("instruction message is truncated")
    return data[:-1] if data.endswith(b"\x00") else data


def encoder_of(msg: InstructionEmbedding) -> str | None:
    """The encoder identity an embedding message announces (None when it names none)."""
    return msg.encoder or None


class InstructionEncoderNode(Node):
    def __init__(self, **kwargs):
        super().__init__("instruction_encoder", **kwargs)
        self.declare_parameter(
            "checkpoint",
            DEFAULT_CHECKPOINT,
            ParameterDescriptor(description="instruction encoder checkpoint (.pt); read at start", read_only=True),
        )
        self.declare_parameter(
            "understand",
            True,
            ParameterDescriptor(
                description="check each instruction is understood before putting it in force (false: embed any text "
                "the tokenizer accepts, as before)"
            ),
        )
        self.declare_parameter(
            "understanding",
            "learned",
            ParameterDescriptor(
                description="the judge of what an instruction means: 'learned' (the understanding model, "
                "sdv_language.learned_gate) or 'rules' (the grammar's word list, sdv_language.understanding)",
                read_only=True,
            ),
        )
        self.declare_parameter(
            "understanding_checkpoint",
            "",
            ParameterDescriptor(description="understanding model checkpoint (.pt); empty: the shipped one", read_only=True),
        )
        judge_name = self.get_parameter("understanding").value
        if judge_name not in ("learned", "rules"):
            raise UnderstandingError(f"understanding must be 'learned' or 'rules', not {judge_name!r}")
        self.understander = None
        if judge_name == "learned":
            self.understander = load_understander(
                self.get_parameter("understanding_checkpoint").value or UNDERSTANDING_CHECKPOINT
            )
        path = self.get_parameter("checkpoint").value
        self.encoder, self.vocab, _ = load(path)
        # Announced in every embedding's layout label, so a consumer can check that it
        # reads embeddings of the encoder it was trained with.
        self.identity = identity(self.encoder, self.vocab)
        self.pub_embedding = self.create_publisher(InstructionEmbedding, "instruction/embedding", LATCHED)
        self.pub_text = self.create_publisher(String, "instruction/normalized", LATCHED)
        self.pub_status = self.create_publisher(String, "instruction/status", RELIABLE)
        self.pub_intent = self.create_publisher(InstructionIntent, "instruction/intent", LATCHED)
        self.dialogue = Dialogue()
        self.declare_parameter(
            "max_rate_hz",
            10.0,
            ranged("instructions accepted per second; more are answered 'too many' and not put in force", 0.01, 1e9),
        )
        self.declare_parameter("max_bytes", 1000, ranged("longest instruction accepted, in bytes", 1, 1_000_000))
        self.declare_parameter(
            "operator_public_key",
            "",
            ParameterDescriptor(
                description="operator's Ed25519 public key (operator.pub, or its folder; sdv-keystore): when set, only "
                "instructions signed with the operator's key are taken; empty: any local text",
                read_only=True,
            ),
        )
        self.declare_parameter(
            "replay_window_s",
            30.0,
            ParameterDescriptor(
                description="authenticated mode: a signature older or newer than this is refused as stale", read_only=True
            ),
        )
        self.verifier: InstructionVerifier | None = None
        key_path = self.get_parameter("operator_public_key").value
        if key_path:
            window = self.get_parameter("replay_window_s").value
            if not window > 0:
                raise AuthenticationError(f"replay_window_s must be positive, not {window}")
            self.verifier = InstructionVerifier(load_public_key(key_path), window_s=window)
        self.create_subscription(String, "instruction/text", self._on_text, TEXT_QOS, raw=True)
        self._recent: dict[str, list[float]] = {}
        self._id: str | None = None
        self._last_answer: tuple[str, float, dict] | None = None
        self._offer: tuple[Understanding, float] | None = None  # what the car asked back about, and when
        self.dropped = 0
        self.refused = 0
        self.accepted = 0
        auth = f", authenticated: operator key {self.verifier.key}" if self.verifier else ""
        if self.encoder.embedding_space:  # distilled into another encoder's space (sdv_language.distill)
            auth = f", distilled, weights {fingerprint(self.encoder, self.vocab)}{auth}"
        self.get_logger().info(f"instruction_encoder ready ({len(self.vocab)} words, identity {self.identity}, {path}{auth})")

    def new_trip(self) -> None:
        """A new trip (the benchmark's next episode): nothing is in force, nothing is held,
        and the last message is no longer a repeat."""
        self.dialogue = Dialogue(seq=self.dialogue.seq)  # intents keep counting up: the policy drops old ones
        self._last_answer = None
        self._offer = None

    @property
    def current(self) -> str | None:
        """The instruction in force (normalised text), None after a cancel or before any."""
        return self.dialogue.current

    def _intent(self, status: dict, intent: dict | None) -> None:
        if intent is not None:
            msg = InstructionIntent(intent=intent["intent"], seq=int(intent["seq"]), instruction=intent["instruction"] or "")
            msg.header.stamp = self.get_clock().now().to_msg()
            self.pub_intent.publish(msg)
        self._publish_status(status)
        self.get_logger().info(status["says"])

    def _understand(self, payload: bytes) -> Understanding | None:
        """The judge's reading (None with `understand` off: any text the tokenizer takes is embedded).
        A bare yes or no answers the question the car asked back (within OFFER_S)."""
        if not self.get_parameter("understand").value:
            return None
        if self.understander is not None:
            if self._offer is not None and time.monotonic() - self._offer[1] < OFFER_S:
                yes = confirmation(payload)
                if yes is not None:
                    offer, self._offer = self._offer[0], None
                    if not yes:
                        return Understanding(False, extra={"confirmed": False})
                    offer.extra["confirmed"] = True
                    return offer
            return judge(payload, self.understander, self.vocab)
        return understand(payload, self.vocab)

    def _refuse(self, reason: str, throttle: bool = False, extra: dict | None = None) -> None:
        self.refused += 1
        keep = f"; keeping {self.current!r}" if self.current else ""
        # two call sites: rclpy refuses one call site logged with different throttles
        # ("Requested logging filters cannot be changed between calls"), which killed the
        # node on the first flood refusal after any other refusal
        if throttle:
            self.get_logger().warning(f"instruction not put in force: {reason}{keep}", throttle_duration_sec=5.0)
        else:
            self.get_logger().warning(f"instruction not put in force: {reason}{keep}")
        self._publish_status(self.dialogue.refusal(reason) | (extra or {}))

    def _allowed(self, sender: str) -> bool:
        """The rate limit, per sender: the operator's key for a verified signed instruction,
        'unsigned' for everything else. Counted after the signature check, so no flood of
        unsigned (or forged) messages can refuse the operator's signed ones."""
        now = time.monotonic()
        recent = [t for t in self._recent.get(sender, []) if now - t < 1.0]
        if len(recent) >= self.get_parameter("max_rate_hz").value:
            self._recent[sender] = recent
            return False
        self._recent[sender] = recent + [now]
        if len(self._recent) > 64:  # senders are keys or 'unsigned': a bound, not a real limit
            self._recent = {sender: self._recent[sender]}
        return True

    def _publish_status(self, status: dict) -> None:
        if self._id is not None:
            status = status | {"id": self._id}
            self._last_answer = (self._id, time.monotonic(), status)
        self.pub_status.publish(String(data=json.dumps(status)))

    def _on_text(self, raw: bytes) -> None:
        self._id = None
        if len(raw) > self.get_parameter("max_bytes").value + 8:
            self._refuse(f"instruction of {len(raw) - 8} bytes; at most {self.get_parameter('max_bytes').value}")
            return
        try:
            payload = string_from_cdr(bytes(raw))
        except InstructionError as exc:
            self._refuse(str(exc))
            return
        # every answer names the message it answers (sdv-say waits for its own)
        self._id = message_id(payload)
        sender = "unsigned"
        if self.verifier is not None:
            try:
                text = self.verifier.verify(payload)
            except AuthenticationError as exc:
                if self._allowed("unsigned"):
                    self._refuse(str(exc))
                else:
                    self.dropped += 1
                return
            sender = f"key:{self.verifier.key}"
            payload = text.encode("utf-8")
        else:
            payload = unwrap_unverified(payload)
        if not self._allowed(sender):
            self.dropped += 1
            rate = self.get_parameter("max_rate_hz").value
            self._refuse(f"too many instructions: at most {rate:g} per second are taken", throttle=True)
            self._last_answer = None  # not acted on: the same message again is taken
            return
        # the same message again at once (sdv-say re-sending it) is answered again, not acted on twice
        last = self._last_answer
        if last is not None and last[0] == self._id and time.monotonic() - last[1] < REPEAT_S:
            self.pub_status.publish(String(data=json.dumps(last[2])))
            return
        self._act_on(payload)

    def _act_on(self, payload: bytes) -> None:
        """Judge one message and act on it: an intent, a refusal (the previous instruction
        stays), or a new instruction put in force."""
        # Understood first (sdv_language.understanding): a doubtful instruction is answered
        # and not put in force, so the car keeps doing what it was doing.
        u = self._understand(payload)
        if u is not None and u.offer is not None:
            self._offer = (u.offer, time.monotonic())  # asked back: a 'yes' puts it in force
        elif u is not None and "confirmed" not in u.extra:
            self._offer = None  # anything else said drops the question
        if u is not None and u.extra.get("confirmed") is False:
            self._publish_status(self.dialogue.refusal("all right, not that: say it again, in other words") | u.extra)
            return
        if u is not None and u.intent:
            status, intent = self.dialogue.intent(u.intent)
            self._intent(status | u.extra, intent)
            return
        if u is not None and not u.understood:
            if u.negated and self.current:
                status, intent = self.dialogue.negation(u.negated, u.reason)
                if status["understood"]:
                    self._intent(status | u.extra, intent)
                    return
            self._refuse(u.reason, extra=u.extra)
            return
        try:
            text = u.text if u is not None else normalize(payload)
            emb = embed_text(self.encoder, self.vocab, text)
        except InstructionError as exc:
            self._refuse(str(exc))
            return
        unknown = self.vocab.unknown(text.split())
        msg = InstructionEmbedding(encoder=self.identity, embedding=emb.astype("float32").tolist())
        msg.header.stamp = self.get_clock().now().to_msg()
        self.pub_embedding.publish(msg)
        self.pub_text.publish(String(data=text))
        self.accepted += 1
        status = {"text": text, "unknown_words": unknown} | self.dialogue.instruction(text, u.decisions if u is not None else [])
        if u is not None:
            status.update(decisions=u.decisions, corrected=u.corrected, ignored=u.ignored, **u.extra)
        self._publish_status(status)
        self.get_logger().info(f"instruction: {text!r}" + (f" (unknown words: {unknown})" if unknown else ""))


def main(args=None) -> None:
    run_node(
        InstructionEncoderNode, "instruction_encoder", (EncoderCheckpointError, AuthenticationError, UnderstandingError), args
    )


if __name__ == "__main__":
    main()
