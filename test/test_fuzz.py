"""Property-based fuzzing of the input surfaces (hypothesis): whatever arrives, the check
answers with a result or a ValueError naming the problem, never another exception, and
a good input comes out unchanged. The default suite runs a bounded number of examples;
`SDV_FUZZ_EXAMPLES=5000 ./run.sh test -m fuzz` runs long."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from sensor_msgs.msg import Image

from sdv_language.tokenizer import Vocabulary
from sdv_language.understanding import INTENTS, understand
from sdv_sim import ros_io

pytestmark = pytest.mark.fuzz  # in the default suite (bounded); `-m fuzz` selects them alone
N = int(os.environ.get("SDV_FUZZ_EXAMPLES", "150"))
FUZZ = settings(max_examples=N, deadline=None, suppress_health_check=[HealthCheck.too_slow])
VOCAB = Vocabulary.from_grammar()
ENCODINGS = st.sampled_from(["rgb8", "bgr8", "mono8", "32FC1", "16UC1", "", "yuv422", "rgb8\x00"])


@FUZZ
@given(
    w=st.integers(0, 70),
    h=st.integers(0, 40),
    enc=ENCODINGS,
    step=st.integers(0, 400),
    extra=st.integers(-50, 50),
    big=st.booleans(),
)
def test_any_image_is_read_or_refused_with_a_reason(w, h, enc, step, extra, big):
    m = Image()
    m.width, m.height, m.encoding, m.step, m.is_bigendian = w, h, enc, step, int(big)
    m.data = bytes(max(0, h * step + extra))
    try:
        a = ros_io.image_array(m)
    except ValueError:
        return
    assert a.shape[:2] == (h, w)


@FUZZ
@given(h=st.integers(1, 30), w=st.integers(1, 30), pad=st.integers(0, 16), enc=st.sampled_from(["rgb8", "mono8", "32FC1"]))
def test_a_good_image_comes_out_unchanged_with_or_without_padding(h, w, pad, enc):
    ch, dt = {"rgb8": (3, np.uint8), "mono8": (1, np.uint8), "32FC1": (1, np.float32)}[enc]
    rng = np.random.default_rng(h * 100 + w)
    img = (rng.random((h, w, ch)) * 200).astype(dt)
    row = img[0].nbytes
    padded = np.zeros((h, row + pad * np.dtype(dt).itemsize), np.uint8)
    padded[:, :row] = img.reshape(h, -1).view(np.uint8)
    m = Image()
    m.width, m.height, m.encoding, m.step = w, h, enc, padded.shape[1]
    m.data = padded.tobytes()
    out = ros_io.image_array(m)
    assert (out.reshape(h, w, ch) == img).all()


@FUZZ
@given(axes=st.tuples(*[st.floats(allow_nan=True, allow_infinity=True, width=32)] * 3))
def test_any_control_round_trips(axes):
    c = ros_io.parse_control(ros_io.control_msg(*axes, ros_io.stamp_of(1.0)))
    assert all((a == b) or (math.isnan(a) and math.isnan(b)) for a, b in zip(c, axes, strict=True))


@FUZZ
@given(
    text=st.one_of(
        st.text(max_size=200),
        st.binary(max_size=200),
        st.lists(
            st.sampled_from(
                VOCAB.words[2:] + ["please", "don't", "no", ",", "u-turn", "church", "rigth", "lfet", "!", "\x00", "\u200b"]
            ),
            max_size=20,
        ).map(" ".join),
    )
)
def test_understanding_never_raises_and_an_understood_text_is_in_the_vocabulary(text):
    u = understand(text, VOCAB)
    if u.understood and u.intent:  # "continue", "stop": a control intent, no route of its own
        assert u.intent in INTENTS and not u.decisions
    elif u.understood:
        assert u.decisions and all(w in VOCAB.index for w in u.text.split())
        assert understand(u.text, VOCAB).decisions == u.decisions  # stable on its own output
    else:
        assert u.reason


BAGS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "bags", "sample")


@settings(
    max_examples=max(8, N // 10), deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture]
)
@given(
    damage=st.sampled_from(["flip", "truncate", "delete"]),
    where=st.floats(0, 1, exclude_max=True),
    n=st.integers(1, 64),
    target=st.sampled_from(["mcap", "metadata.yaml", "episode.json", "SHA256SUMS"]),
    xor=st.integers(1, 255),
)
# the seal's last newline flipped to a vertical tab, which str.splitlines() read as a newline
@example(damage="flip", where=0.99609375, n=1, target="SHA256SUMS", xor=1)
def test_a_damaged_bag_is_trusted_whole_or_skipped_with_a_reason(tmp_path_factory, damage, where, n, target, xor):
    """Byte flips, truncation and deleted files at random places: a sealed bag is either
    fully trusted (its checksums pass) or skipped with a reason, never partially used."""
    import shutil
    from pathlib import Path

    from sdv_data.bag_io import BagIntegrityError, verify_checksums
    from sdv_data.dataset import BagDataset

    src = sorted(p for p in Path(BAGS).iterdir() if p.is_dir() and not p.name.startswith("."))[0]
    root = tmp_path_factory.mktemp("bags")
    bag = root / src.name
    shutil.copytree(src, bag)
    f = next(bag.glob("*.mcap")) if target == "mcap" else bag / target
    if damage == "delete":
        f.unlink()
    else:
        data = bytearray(f.read_bytes())
        i = int(where * len(data))
        if damage == "flip":
            for j in range(i, min(len(data), i + n)):
                data[j] ^= xor
        else:
            data = data[:i]
        f.write_bytes(bytes(data))
    ds = BagDataset(root, cache_dir=root / ".cache")
    assert len(ds.episodes) == 0 and len(ds.skipped) == 1 and ds.skipped[0][1], ds.skipped
    if damage == "delete" and target == "episode.json":
        return  # no longer an episode bag at all (skipped: no episode.json)
    with pytest.raises(BagIntegrityError):
        verify_checksums(bag)
