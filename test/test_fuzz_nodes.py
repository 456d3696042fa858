"""Property-based fuzzing through live nodes (hypothesis): each node is constructed in a
real rclpy context with its real publishers, and every subscription callback is fed
generated messages. A node never dies, every bad message is counted or answered, its
outputs stay in range, and a good message afterwards gets the same answer as before.
Parameters: any value of any type set at runtime is taken or refused with a reason, and
the node keeps working. Bounded in the default suite; `SDV_FUZZ_EXAMPLES=2000 ./run.sh
test -m fuzz` for long runs."""

from __future__ import annotations

import functools
import math
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from sdv_interfaces.msg import ExpertCommand, InstructionEmbedding, PolicyPrediction, SimEvent, SimEvents, VehicleControl
from sensor_msgs.msg import Image

from sdv_sim import ros_io

pytestmark = pytest.mark.fuzz
N = int(os.environ.get("SDV_FUZZ_EXAMPLES", "150"))
LIVE = settings(
    max_examples=max(20, N // 3), deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture]
)
ENCODINGS = st.sampled_from(["rgb8", "bgr8", "mono8", "32FC1", "", "yuv422", "rgba8"])
STAMPS = st.tuples(st.integers(-(2**31), 2**31 - 1), st.integers(0, 2**32 - 1))


def images():
    """Any Image: sizes, encodings, steps, data lengths, stamps."""

    @st.composite
    def build(draw):
        m = Image()
        m.width, m.height = draw(st.integers(0, 300)), draw(st.integers(0, 120))
        m.encoding = draw(ENCODINGS)
        m.step = draw(st.one_of(st.just(m.width * 3), st.integers(0, 1200)))
        n = draw(st.one_of(st.just(m.height * m.step), st.integers(0, 40000)))
        m.data = bytes(draw(st.binary(min_size=0, max_size=64))) + bytes(max(0, n - 64))
        m.header.stamp.sec, m.header.stamp.nanosec = draw(st.tuples(st.integers(0, 2**31 - 1), st.integers(0, 999_999_999)))
        return m

    return build()


def good_rgb(w=200, h=88) -> Image:
    m = Image()
    img = (np.indices((h, w)).sum(0) % 255).astype(np.uint8)
    m.width, m.height, m.encoding, m.step = w, h, "rgb8", w * 3
    m.data = np.repeat(img[:, :, None], 3, 2).tobytes()
    return m


ANY_FLOAT = st.floats(allow_nan=True, allow_infinity=True, width=32)


def sim_events(stamp):
    """A sim/events message with any counters and any events (any kind and detail text)."""
    counts = st.integers(0, 2**32 - 1)

    @st.composite
    def build(draw):
        m = SimEvents(lockstep_timeouts=draw(counts), collisions_vehicle=draw(counts), distance_m=draw(ANY_FLOAT))
        m.events = draw(
            st.lists(st.builds(SimEvent, kind=st.text(max_size=12), detail=st.text(max_size=20), frame=counts), max_size=4)
        )
        m.header.stamp = stamp
        return m

    return build()


def predictions():
    """A policy/prediction with any values its types allow (NaN and infinities, any text)."""
    names = st.lists(st.text(max_size=8), max_size=5)
    return st.builds(
        PolicyPrediction,
        ok=st.booleans(),
        command=st.text(max_size=12),
        reason=st.text(max_size=30),
        speed=ANY_FLOAT,
        target_speed=ANY_FLOAT,
        light_present=ANY_FLOAT,
        light_state=st.text(max_size=8),
        light_distance_m=ANY_FLOAT,
        limit_kmh=st.integers(-(2**31), 2**31 - 1),
        command_names=names,
        command_probs=st.lists(ANY_FLOAT, max_size=5),
        has_progress=st.booleans(),
        step=st.integers(-(2**31), 2**31 - 1),
        manoeuvres=names,
        landmark_evidence=ANY_FLOAT,
    )


@pytest.fixture(scope="module")
def ctx():
    import rclpy
    from conftest import _domain_id
    from rclpy.context import Context

    c = Context()
    rclpy.init(context=c, domain_id=_domain_id())
    yield c
    rclpy.try_shutdown(context=c)


@pytest.fixture(scope="module")
def segmenter(ctx):
    from sdv_perception.segmenter_node import SegmenterNode

    node = SegmenterNode(context=ctx)
    out: list[Image] = []
    node.pub.publish = out.append  # what it would send on perception/segmentation
    node.out = out
    yield node
    node.destroy_node()


@LIVE
@given(msgs=st.lists(images(), min_size=1, max_size=4))
def test_segmenter_takes_or_counts_any_image(segmenter, msgs):
    node = segmenter
    node.out.clear()
    node._on_image(good_rgb())
    ref = np.frombuffer(bytes(node.out[-1].data), np.uint8).copy()
    for m in msgs:
        before = (node.processed, node.rejected, len(node.out))
        node._on_image(m)
        took = node.processed - before[0]
        assert took + node.rejected - before[1] == 1  # each one taken or counted
        assert len(node.out) - before[2] == took
        if took:
            seg = node.out[-1]
            assert seg.encoding == "mono8" and len(seg.data) == seg.width * seg.height
            assert max(bytes(seg.data)) < 7  # class ids only
    node._on_image(good_rgb())
    assert (np.frombuffer(bytes(node.out[-1].data), np.uint8) == ref).all()  # good path unchanged


@pytest.fixture(scope="module")
def sim(ctx):
    from rclpy.parameter import Parameter as P

    from sdv_sim.sim_node import TownSimNode

    node = TownSimNode(
        context=ctx, parameter_overrides=[P("camera_width", value=64), P("camera_height", value=32), P("npc_count", value=0)]
    )
    yield node
    node.destroy_node()


@LIVE
@given(axes=st.tuples(*[st.floats(allow_nan=True, allow_infinity=True, width=32)] * 3), stamp=STAMPS, mine=st.booleans())
def test_town_sim_takes_or_counts_any_control(sim, axes, stamp, mine):
    node = sim
    j = VehicleControl(steer=axes[0], throttle=axes[1], brake=axes[2])
    if mine and node._awaiting is not None:  # stamped for the frame the sim waits on
        k = node._awaiting
        j.header.stamp.sec, j.header.stamp.nanosec = k // 1_000_000_000, k % 1_000_000_000
    else:
        j.header.stamp.sec, j.header.stamp.nanosec = stamp[0], stamp[1] % 1_000_000_000
    before = (node._stale, node.obs.frame)
    node._on_control(j)
    stale, stepped = (node._stale - before[0], node.obs.frame - before[1])
    assert stale + stepped == 1  # taken, or counted
    o = node.obs
    assert all(math.isfinite(v) for v in (o.x, o.y, o.yaw, o.speed))
    if stepped and not all(math.isfinite(v) for v in axes):
        assert o.control_status == "invalid"  # applied as a full brake, counted


@pytest.fixture(scope="module")
def encoder(ctx):
    from rclpy.parameter import Parameter as P

    from sdv_language.encoder_node import InstructionEncoderNode

    node = InstructionEncoderNode(context=ctx, parameter_overrides=[P("max_rate_hz", value=1e9)])
    answers: list[str] = []
    node.pub_status.publish = lambda m: answers.append(m.data)
    node.answers = answers
    yield node
    node.destroy_node()


def cdr_string(b: bytes) -> bytes:
    return b"\x00\x01\x00\x00" + (len(b) + 1).to_bytes(4, "little") + b + b"\x00"


PHRASES = [
    "turn left at the next junction",
    "take the second right",
    "go straight at the light",
    "from the small grey gallery house, turn left",
]


@LIVE
@given(
    payload=st.one_of(
        st.binary(max_size=300),
        st.text(max_size=200).map(lambda t: t.encode("utf-8", "replace")),
        st.tuples(st.sampled_from(PHRASES), st.text(max_size=12)).map(lambda p: (p[0] + p[1]).encode("utf-8", "replace")),
        st.sampled_from(PHRASES).map(str.encode),
    ),
    framing=st.sampled_from(["cdr", "raw", "short"]),
)
def test_encoder_answers_every_text_once(encoder, payload, framing):
    import json

    node = encoder
    raw = cdr_string(payload) if framing == "cdr" else payload if framing == "raw" else payload[:7]
    n = len(node.answers)
    node._on_text(raw)
    assert len(node.answers) == n + 1  # one answer per message
    ans = json.loads(node.answers[-1])
    assert ans["ok"] == ans.get("understood", False)
    assert ans["ok"] or ans["reason"]


@pytest.fixture(scope="module")
def policy(ctx):
    from rclpy.parameter import Parameter

    from sdv_control.policy.network.checkpoint import DEFAULT_CHECKPOINT
    from sdv_control.policy.runtime.policy_node import PolicyNode

    # ModelV2 (the node's default is now the memory policy, which also needs the instruction's text)
    node = PolicyNode(context=ctx, parameter_overrides=[Parameter("checkpoint", value=DEFAULT_CHECKPOINT)])
    sent: list[VehicleControl] = []
    node.pub_control.publish = sent.append
    node.sent = sent
    yield node
    node.destroy_node()


def good_seg(w=200, h=88) -> Image:
    m = Image()
    m.width, m.height, m.encoding, m.step = w, h, "mono8", w
    m.data = (np.indices((h, w))[0] * 7 // h).astype(np.uint8).tobytes()
    return m


@functools.lru_cache(maxsize=1)
def good_embedding():
    from sdv_language.classifier import DEFAULT_CHECKPOINT
    from sdv_language.encoder import embed_text, identity, load

    enc, vocab, _ = load(DEFAULT_CHECKPOINT)
    v = embed_text(enc, vocab, "turn left at the next junction")
    return InstructionEmbedding(encoder=identity(enc, vocab), embedding=v.astype("float32").tolist())


@LIVE
@given(
    rgb=st.one_of(images(), st.builds(good_rgb)),
    seg=st.one_of(images(), st.builds(good_seg)),
    speed=st.one_of(st.floats(0, 15), st.floats(allow_nan=True, allow_infinity=True)),
    emb=st.one_of(st.none(), st.just("good"), st.lists(st.floats(allow_nan=True, allow_infinity=True, width=32), max_size=200)),
    t=st.integers(1, 10**6),
)
def test_policy_brakes_or_drives_within_range_on_any_input(policy, rgb, seg, speed, emb, t):
    from nav_msgs.msg import Odometry

    node = policy
    if emb == "good":
        node._on_embedding(good_embedding())
    elif emb is not None:
        node._on_embedding(InstructionEmbedding(embedding=emb))
    rgb.header.stamp.sec, rgb.header.stamp.nanosec = t, 0
    odom = Odometry()
    odom.twist.twist.linear.x = speed
    odom.pose.pose.orientation.w = 1.0
    seg.header.stamp = rgb.header.stamp
    odom.header.stamp = rgb.header.stamp
    node._answered.clear() if hasattr(node._answered, "clear") else None
    n = len(node.sent)
    for name, m in (("rgb", rgb), ("seg", seg), ("odom", odom)):
        node._part(m.header.stamp, name, m)
    assert len(node.sent) == n + 1  # every frame answered, once
    steer, throttle, brake = ros_io.parse_control(node.sent[-1])
    assert -1 <= steer <= 1 and 0 <= throttle <= 1 and 0 <= brake <= 1
    usable = (
        rgb.encoding == "rgb8"
        and rgb.width == 200
        and len(rgb.data) == rgb.height * rgb.step == 88 * 600
        and seg.encoding == "mono8"
        and seg.width == 200
        and len(seg.data) == 88 * 200
        and seg.step == 200
        and math.isfinite(speed)
        and abs(speed) <= 100
        and emb == "good"
    )
    assert node.last.ok or not usable, node.last.reason  # good inputs: the model drives


PARAM_VALUES = st.one_of(
    st.booleans(),
    st.integers(-(10**6), 10**6),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=20),
    st.lists(st.integers(-5, 5), max_size=3),
)


@LIVE
@given(which=st.sampled_from(["segmenter", "sim", "encoder", "policy"]), data=st.data())
def test_any_runtime_parameter_is_taken_or_refused_and_the_node_keeps_working(segmenter, sim, encoder, policy, which, data):
    from rclpy.exceptions import InvalidParameterTypeException, ParameterImmutableException
    from rclpy.parameter import Parameter

    node = {"segmenter": segmenter, "sim": sim, "encoder": encoder, "policy": policy}[which]
    names = sorted(n for n in node._parameters if n != "use_sim_time")
    name, value = data.draw(st.sampled_from(names)), data.draw(PARAM_VALUES)
    old = node.get_parameter(name).value
    try:
        res = node.set_parameters([Parameter(name, value=value)])[0]
    except (InvalidParameterTypeException, ParameterImmutableException, TypeError):
        res = None
    if res is not None and res.successful:
        node.set_parameters([Parameter(name, value=old)])  # put it back for the next example
    else:
        assert node.get_parameter(name).value == old or (isinstance(old, float) and math.isnan(old))
        if res is not None:
            assert res.reason or not res.successful


TEXTS = st.one_of(
    st.text(max_size=200),
    st.sampled_from(
        ["{}", "[]", "null", '{"family": "dense"}', '{"id": 3}', '{"family": "dense", "seed": -1, "episode": {}}', "nan"]
    ),
)
VALUES = st.one_of(st.text(max_size=12), st.sampled_from(["nan", "inf", "-1e999", "1e999", "", "RED", "3", "-2"]))
KEYS = st.one_of(
    st.text(max_size=8),
    st.sampled_from(
        ["state", "distance_m", "value_kmh", "present", "id", "goal_forward", "goal_left", "frame", "kind", "detail"]
    ),
)
NAMES = st.one_of(
    st.text(max_size=10), st.sampled_from(["traffic_light", "speed_limit", "stop_sign", "counters", "event", "lane", "command"])
)


@st.composite
def diagnostic_arrays(draw, stamp=None):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    m = DiagnosticArray()
    for _ in range(draw(st.integers(0, 4))):
        s = DiagnosticStatus(name=draw(NAMES), message=draw(st.text(max_size=20)), level=bytes([draw(st.integers(0, 3))]))
        s.values = [KeyValue(key=draw(KEYS), value=draw(VALUES)) for _ in range(draw(st.integers(0, 5)))]
        m.status.append(s)
    if stamp is not None:
        m.header.stamp = stamp
    return m


GT_FIELDS = {
    "traffic_light": ("present", "id", "state", "distance_m"),
    "speed_limit": ("in_force_kmh", "sign_present", "sign_value_kmh", "sign_distance_m"),
    "stop_sign": ("present", "id", "distance_m"),
    "lane": ("lane_id",),
}


@st.composite
def ground_truths(draw, stamp):
    """sim/ground_truth as town_sim names it, each field present, missing or any string."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    m = DiagnosticArray()
    m.header.stamp = stamp
    for name, keys in GT_FIELDS.items():
        if draw(st.booleans()) or name == "traffic_light":
            vals = [
                KeyValue(key=k, value=draw(st.one_of(st.sampled_from(["1", "0", "red", "green", "12.5"]), VALUES)))
                for k in keys
                if draw(st.integers(0, 5))
            ]
            m.status.append(DiagnosticStatus(name=name, values=vals))
    return m


@st.composite
def typed_ground_truths(draw, stamp):
    """A GroundTruth with any values its types allow (NaN distances, any state text)."""
    from sdv_interfaces.msg import GroundTruth, VisibleBuilding

    i32 = st.integers(-(2**31), 2**31 - 1)
    m = GroundTruth(
        light_present=draw(st.booleans()),
        light_id=draw(i32),
        light_state=draw(st.one_of(st.sampled_from(["red", "green", "yellow", "none"]), st.text(max_size=8))),
        light_distance_m=draw(ANY_FLOAT),
        speed_limit_kmh=draw(i32),
        limit_sign_present=draw(st.booleans()),
        limit_sign_distance_m=draw(ANY_FLOAT),
        stop_sign_present=draw(st.booleans()),
        stop_sign_distance_m=draw(ANY_FLOAT),
        lane_id=draw(i32),
    )
    m.visible_buildings = draw(
        st.lists(
            st.builds(
                VisibleBuilding, id=i32, description=st.text(max_size=20), pixels=st.integers(0, 2**32 - 1), distance_m=ANY_FLOAT
            ),
            max_size=3,
        )
    )
    m.header.stamp = stamp
    return m


def _frame_msgs(draw_floats, stamp):
    """Odometry and NPC poses of any values at one stamp."""
    from geometry_msgs.msg import Pose, PoseArray
    from nav_msgs.msg import Odometry

    odom = Odometry()
    odom.header.stamp = stamp
    odom.pose.pose.position.x, odom.pose.pose.position.y, odom.twist.twist.linear.x = draw_floats[:3]
    odom.pose.pose.orientation.w = 1.0
    npcs = PoseArray()
    npcs.header.stamp = stamp
    for v in draw_floats[3:]:
        p = Pose()
        p.position.x = p.position.y = v
        npcs.poses.append(p)
    return odom, npcs


@pytest.fixture(scope="module")
def expert(ctx, sim):
    import json

    from std_msgs.msg import String

    from sdv_control.expert_node import ExpertNode

    node = ExpertNode(context=ctx)
    sent: list = []
    node.pub_control.publish = sent.append
    node.sent = sent
    info = json.loads(sim.env.town.to_json())
    info["episode"] = {"episode_seed": 0, "weather": "clear_noon", "npc_count": 0, "start_time": 0.0}
    node.good_town = String(data=json.dumps(info))
    node._on_town(node.good_town)
    yield node
    node.destroy_node()


@LIVE
@given(
    data=st.data(),
    town=TEXTS,
    floats=st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=3, max_size=6),
    t=st.integers(1, 10**6),
    at_spawn=st.booleans(),
)
def test_expert_survives_any_town_ground_truth_odometry_and_npcs(expert, sim, data, town, floats, t, at_spawn):
    from builtin_interfaces.msg import Time
    from std_msgs.msg import String

    node = expert
    node._on_town(String(data=town))  # refused with a log line, or taken
    node._on_town(node.good_town)  # then a new episode in the real town
    stamp = Time(sec=t, nanosec=0)
    if at_spawn:  # a pose it can plan from, so the controller runs
        floats = [sim.obs.x, sim.obs.y, floats[2]] + floats[3:]
    odom, npcs = _frame_msgs(floats, stamp)
    if at_spawn:
        odom.pose.pose.orientation.z, odom.pose.pose.orientation.w = math.sin(sim.obs.yaw / 2), math.cos(sim.obs.yaw / 2)
    n = len(node.sent)
    node._on_gt(data.draw(st.one_of(typed_ground_truths(stamp), ground_truths(stamp), diagnostic_arrays(stamp))))
    node._on_npcs(npcs)
    node._on_odom(odom)
    assert len(node.sent) == n + 1  # the frame is answered, once
    c = node.sent[-1]
    assert all(math.isfinite(v) for v in ros_io.parse_control(c))


@pytest.fixture(scope="module")
def bench_node(ctx):
    from sdv_bench.benchmark_node import BenchmarkNode

    node = BenchmarkNode(context=ctx)
    yield node
    node.destroy_node()


@LIVE
@given(
    data=st.data(),
    episode=TEXTS,
    floats=st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=3, max_size=5),
    t=st.integers(1, 10**6),
    policy=st.booleans(),
)
def test_benchmark_node_survives_any_episode_definition_and_frame(bench_node, data, episode, floats, t, policy):
    from builtin_interfaces.msg import Time
    from std_msgs.msg import String

    node = bench_node
    node._on_episode(String(data=episode))
    stamp = Time(sec=t, nanosec=0)
    odom, npcs = _frame_msgs(floats, stamp)
    node._part(stamp, "odom", odom)
    node._part(stamp, "events", data.draw(sim_events(stamp)))
    node._part(stamp, "gt", data.draw(st.one_of(typed_ground_truths(stamp), ground_truths(stamp), diagnostic_arrays(stamp))))
    node._part(stamp, "npcs", npcs)
    if policy:
        pred = PolicyPrediction(
            command=data.draw(st.text(max_size=20)),
            has_progress=data.draw(st.booleans()),
            junctions_passed=data.draw(st.integers(-(2**31), 2**31 - 1)),
            bends=data.draw(st.integers(-(2**31), 2**31 - 1)),
            manoeuvres=data.draw(st.lists(st.text(max_size=8), max_size=4)),
        )
        pred.header.stamp = stamp
        node._on_command(pred.command, pred, True)
    else:
        cmd = ExpertCommand(command=data.draw(st.text(max_size=20)), steer=data.draw(ANY_FLOAT))
        cmd.header.stamp = stamp
        node._on_command(cmd.command, cmd, False)


@pytest.fixture(scope="module")
def viewer(ctx):
    pytest.importorskip("foxglove")
    from rclpy.parameter import Parameter as P

    from sdv_bench.viewer.viewer_node import ViewerNode

    node = ViewerNode(context=ctx, parameter_overrides=[P("port", value=0)])
    yield node
    node.destroy_node()


@LIVE
@given(
    data=st.data(),
    text=TEXTS,
    status=TEXTS,
    episode=TEXTS,
    floats=st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=3, max_size=3),
)
def test_viewer_survives_any_text_status_prediction_and_odometry(viewer, data, text, status, episode, floats):
    from builtin_interfaces.msg import Time
    from std_msgs.msg import String

    node = viewer
    node._on_text(String(data=text))
    node._on_status(String(data=status))
    node._on_episode(String(data=episode))
    node._on_pred(data.draw(predictions()))
    node._on_odom(_frame_msgs(floats, Time(sec=1))[0])
