"""town_sim over real rclpy: lockstep exchange with a test controller, reset, bad input."""

from __future__ import annotations

import json

from conftest import spin_until
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sdv_interfaces.msg import GroundTruth, SimEvents, VehicleControl
from sensor_msgs.msg import Image
from std_msgs.msg import String
from std_srvs.srv import Trigger

from sdv_sim import ros_io
from sdv_sim.sim_node import TownSimNode

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


class Driver(Node):
    """Answers every odometry frame with a control carrying the same stamp."""

    def __init__(self, context, axes=(0.0, 0.4, 0.0)):
        super().__init__("test_driver", context=context)
        self.axes = list(axes)
        self.stamps, self.gt_stamps, self.rgb_stamps, self.events = [], [], [], []
        self.pub = self.create_publisher(VehicleControl, "vehicle/control", RELIABLE)
        self.create_subscription(Odometry, "vehicle/odometry", self.on_odom, RELIABLE)
        self.create_subscription(
            GroundTruth, "sim/ground_truth", lambda m: self.gt_stamps.append(ros_io.stamp_ns(m.header.stamp)), RELIABLE
        )
        self.create_subscription(SimEvents, "sim/events", self.events.append, RELIABLE)
        self.create_subscription(
            Image,
            "camera/rgb/image_raw",
            lambda m: self.rgb_stamps.append(ros_io.stamp_ns(m.header.stamp)),
            qos_profile_sensor_data,
        )
        self.speeds = []

    def on_odom(self, msg: Odometry) -> None:
        self.stamps.append(ros_io.stamp_ns(msg.header.stamp))
        self.speeds.append(msg.twist.twist.linear.x)
        steer, throttle, brake = self.axes
        self.pub.publish(VehicleControl(header=msg.header, steer=steer, throttle=throttle, brake=brake))


def _sim(context, **params):
    over = [Parameter("camera_width", value=160), Parameter("camera_height", value=72)]
    over += [Parameter(k, value=v) for k, v in params.items()]
    return TownSimNode(context=context, parameter_overrides=over)


def test_lockstep_exchange(ros_context):
    ctx, _ = ros_context
    sim = _sim(ctx, max_frames=30, npc_count=2)
    drv = Driver(ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(sim)
    ex.add_node(drv)
    try:
        assert spin_until(ex, lambda: sim.obs.frame >= 30, timeout=30.0)
        spin_until(ex, lambda: len(drv.stamps) >= 31, timeout=5.0)
        # Every frame 0..30 came once, 0.1 s apart, in order, and none timed out.
        assert drv.stamps[-31:] == [int(k * 1e8) for k in range(31)]
        assert sim.obs.counters.lockstep_timeouts == 0
        assert drv.speeds[-1] > 1.0  # the controls were applied
        assert set(drv.stamps) <= set(drv.gt_stamps) | {drv.stamps[-1]}
        assert drv.rgb_stamps and set(drv.rgb_stamps) <= set(drv.stamps)
        counters = ros_io.event_counters(drv.events[-1])
        assert counters["lockstep_timeouts"] == 0 and counters["distance_m"] > 5.0
        # every counter of the simulator is on the wire, by its own name
        assert set(vars(sim.obs.counters)) | {"stale_controls"} == set(counters)
    finally:
        ex.shutdown()
        sim.destroy_node()
        drv.destroy_node()


def test_tf_tree_follows_the_car_on_sim_time(ros_context):
    """/tf per frame (map -> odom -> base_link, the odometry's pose, stamped with the
    frame's sim time) and /tf_static latched for a late subscriber (base_link ->
    camera_link -> camera_optical)."""
    from tf2_msgs.msg import TFMessage

    ctx, _ = ros_context
    sim = _sim(ctx)
    drv = Driver(ctx)
    tf: list = []
    drv.create_subscription(TFMessage, "/tf", tf.append, QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
    odom: dict[int, Odometry] = {}
    keep = lambda m: odom.__setitem__(ros_io.stamp_ns(m.header.stamp), m)  # noqa: E731
    drv.create_subscription(Odometry, "vehicle/odometry", keep, RELIABLE)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(sim)
    ex.add_node(drv)
    try:
        assert spin_until(ex, lambda: sim.obs.frame >= 10 and len(tf) >= 10, timeout=30.0)
        late = Node("late", context=ctx)  # joins after /tf_static was sent
        static: list = []
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        late.create_subscription(TFMessage, "/tf_static", static.append, latched)
        ex.add_node(late)
        assert spin_until(ex, lambda: static, timeout=10.0)
        chain = {t.child_frame_id: t.header.frame_id for t in static[0].transforms}
        assert chain == {"camera_link": "base_link", "camera_optical": "camera_link"}
        cam = next(t for t in static[0].transforms if t.child_frame_id == "camera_link").transform.translation
        assert (cam.x, cam.y, cam.z) == (sim.cam.mount_forward, sim.cam.mount_left, sim.cam.mount_height)
        msg = tf[-1]
        assert [(t.header.frame_id, t.child_frame_id) for t in msg.transforms] == [("map", "odom"), ("odom", "base_link")]
        k = ros_io.stamp_ns(msg.transforms[1].header.stamp)
        assert k in odom and k % 100_000_000 == 0  # a frame's sim time, the odometry's stamp
        car, pose = msg.transforms[1].transform, odom[k].pose.pose
        assert (car.translation.x, car.translation.y) == (pose.position.x, pose.position.y)
        assert (car.rotation.z, car.rotation.w) == (pose.orientation.z, pose.orientation.w)
        late.destroy_node()
    finally:
        ex.shutdown()
        sim.destroy_node()
        drv.destroy_node()


def test_timeout_is_counted_and_bad_controls_do_not_kill_the_node(ros_context):
    ctx, _ = ros_context
    sim = _sim(ctx, lockstep_timeout_s=0.2, max_frames=5)
    helper = Node("helper", context=ctx)
    pub = helper.create_publisher(VehicleControl, "vehicle/control", RELIABLE)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(sim)
    ex.add_node(helper)
    try:
        spin_until(ex, lambda: sim.count_subscribers("vehicle/control") > 0, timeout=3.0)
        stale = VehicleControl(steer=0.1)  # stamped for no frame: counted as stale, dropped
        stale.header.stamp = ros_io.stamp_of(999.0)
        pub.publish(stale)
        nan = VehicleControl(steer=float("nan"))
        nan.header.stamp = ros_io.stamp_of(0.0)
        pub.publish(nan)
        # Nobody answers frames 1..: each one times out, is counted, and the sim goes on.
        assert spin_until(ex, lambda: sim.obs.frame >= 5, timeout=10.0)
        assert sim._stale >= 1
        assert sim.obs.counters.invalid_controls >= 1
        assert sim.obs.counters.lockstep_timeouts >= 3
    finally:
        ex.shutdown()
        sim.destroy_node()
        helper.destroy_node()


def test_reset_service_and_parameter_validation(ros_context):
    ctx, _ = ros_context
    sim = _sim(ctx)
    client_node = Node("client", context=ctx)
    towns: list[str] = []
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    client_node.create_subscription(String, "sim/town", lambda m: towns.append(m.data), latched)
    cli = client_node.create_client(Trigger, "town_sim/reset")
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(sim)
    ex.add_node(client_node)
    try:
        assert spin_until(ex, lambda: len(towns) >= 1, timeout=5.0)  # latched: late joiner gets it
        assert json.loads(towns[-1])["family"] == "dense"
        res = sim.set_parameters([Parameter("town_family", value="atlantis")])
        assert not res[0].successful and "dense, sparse" in res[0].reason
        sim.set_parameters([Parameter("town_family", value="sparse"), Parameter("town_seed", value=3)])
        assert cli.wait_for_service(timeout_sec=5.0)
        fut = cli.call_async(Trigger.Request())
        ex.spin_until_future_complete(fut, timeout_sec=20.0)
        assert fut.result().success, fut.result().message
        assert spin_until(ex, lambda: json.loads(towns[-1])["family"] == "sparse", timeout=5.0)
        assert sim.env.town.name == "sparse-3"
        assert json.loads(towns[-1])["episode"]["start_time"] > 0.0  # the clock never runs back
    finally:
        ex.shutdown()
        sim.destroy_node()
        client_node.destroy_node()


def test_free_running_mode_steps_without_a_controller(ros_context):
    ctx, _ = ros_context
    sim = _sim(ctx, mode="free", real_time_factor=20.0, max_frames=15)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(sim)
    try:
        assert spin_until(ex, lambda: sim.obs.frame >= 15, timeout=20.0)
        assert sim.obs.counters.lockstep_timeouts == 0
    finally:
        ex.shutdown()
        sim.destroy_node()


def test_a_stamp_just_under_a_whole_second_is_that_second_not_the_one_before():
    """Found in a long collection: town_sim's time base, a running sum of episode lengths,
    reached 844.9999999999999 s; its stamp came out as 844 s (the fraction rounded to a
    whole second and wrapped), before the expert's episode start, so no frame was ever
    answered and the worker waited forever."""
    from sdv_sim.ros_io import stamp_ns, stamp_of

    assert (stamp_of(844.9999999999999).sec, stamp_of(844.9999999999999).nanosec) == (845, 0)
    assert stamp_ns(stamp_of(0.1 + 0.2)) == 300_000_000
    t, last = 0.0, -1
    for k in range(1, 20_001):  # 0.1 s frames summed in floats: stamps rise, never a second off
        t += 0.1
        ns = stamp_ns(stamp_of(t))
        assert ns > last and abs(ns - k * 100_000_000) < 1_000
        last = ns
