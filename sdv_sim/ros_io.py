"""Conversions between simulator observations and their ROS 2 messages: the standard
ones (images, odometry, IMU, GNSS, TF) and sdv_interfaces' (control, ground truth,
events), and the readers that take a message from the live graph or from a bag recorded
before a topic was typed (a DiagnosticArray of strings) alike.

Message classes only (no rclpy node machinery), so they are testable without DDS and
shared by every node that reads what the sim publishes. Images are filled from bytes,
never from numpy arrays (element-wise assignment costs ~50 ms per frame).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Pose, PoseArray, TransformStamped
from nav_msgs.msg import Odometry
from sdv_interfaces.msg import GroundTruth, SimEvent, SimEvents, VehicleControl, VisibleBuilding
from sensor_msgs.msg import CameraInfo, Image, Imu, NavSatFix, NavSatStatus
from tf2_msgs.msg import TFMessage

from .camera import CameraConfig
from .sim_env import Observation

MAP_FRAME = "map"
ODOM_FRAME = "odom"
BASE_FRAME = "base_link"
CAMERA_LINK = "camera_link"
CAMERA_FRAME = "camera_optical"
# camera_link (x forward, y left, z up) -> camera_optical (z forward, x right, y down), REP-103
OPTICAL_ROTATION = (-0.5, 0.5, -0.5, 0.5)


def stamp_of(t: float) -> Time:
    # rounded as a whole, then split: 844.9999999999999 (a sum of 0.1 s frames) is 845 s;
    # rounding the fraction alone wrapped it to 844 s, a stamp one second in the past, and
    # the expert, ignoring frames from before its episode, never answered (a collection
    # worker waited forever on it)
    ns = int(round(t * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def stamp_ns(stamp: Time) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def image_msg(arr: np.ndarray, encoding: str, stamp: Time, frame_id: str = CAMERA_FRAME) -> Image:
    arr = np.ascontiguousarray(arr)
    msg = Image()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.height, msg.width = int(arr.shape[0]), int(arr.shape[1])
    msg.encoding = encoding
    msg.is_bigendian = 0
    msg.step = int(arr.strides[0])
    msg.data = arr.tobytes()
    return msg


def image_array(msg: Image) -> np.ndarray:
    """A view of an Image's pixels for the encodings sdv publishes, or ValueError saying
    what is wrong. Rows padded to `step` (valid in ROS, e.g. from aligned drivers) are
    cropped; an empty image, a step shorter than a row or data of the wrong length is refused."""
    dtypes = {"rgb8": (np.uint8, 3), "bgr8": (np.uint8, 3), "mono8": (np.uint8, 1), "32FC1": (np.float32, 1)}
    if msg.encoding not in dtypes:
        raise ValueError(f"unsupported image encoding {msg.encoding!r}; expected one of {list(dtypes)}")
    if msg.width == 0 or msg.height == 0:
        raise ValueError(f"image is {msg.width}x{msg.height}: empty")
    dt, ch = dtypes[msg.encoding]
    row = msg.width * ch * np.dtype(dt).itemsize
    step = msg.step or row
    if step < row:
        raise ValueError(f"image step {msg.step} is shorter than a row of {msg.width}x{ch} {msg.encoding} ({row} bytes)")
    if msg.is_bigendian and np.dtype(dt).itemsize > 1:
        raise ValueError("big-endian float images are not supported")
    buf = msg.data if isinstance(msg.data, (bytes, memoryview)) else bytes(msg.data)
    if len(buf) != msg.height * step:
        raise ValueError(f"image data has {len(buf)} bytes, {msg.height} rows of step {step} need {msg.height * step}")
    a = np.frombuffer(buf, np.uint8).reshape(msg.height, step)[:, :row]
    a = a.view(dt) if step == row else np.ascontiguousarray(a).view(dt)
    return a.reshape(msg.height, msg.width, ch) if ch > 1 else a.reshape(msg.height, msg.width)


def camera_info_msg(cam: CameraConfig, stamp: Time) -> CameraInfo:
    fx, fy, cx, cy = cam.intrinsics()
    msg = CameraInfo()
    msg.header.stamp = stamp
    msg.header.frame_id = CAMERA_FRAME
    msg.height, msg.width = cam.height, cam.width
    msg.distortion_model = "plumb_bob"
    msg.d = [0.0] * 5
    msg.k = [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0]
    msg.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    msg.p = [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0]
    return msg


def _yaw_quat(yaw: float):
    return 0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)


def odometry_msg(obs: Observation, stamp: Time) -> Odometry:
    """Pose in the map frame; twist in base_link (linear.x is the speed the thesis uses)."""
    msg = Odometry()
    msg.header.stamp = stamp
    msg.header.frame_id = MAP_FRAME
    msg.child_frame_id = BASE_FRAME
    p = msg.pose.pose
    p.position.x, p.position.y = float(obs.x), float(obs.y)
    q = _yaw_quat(obs.yaw)
    p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = q
    msg.twist.twist.linear.x = float(obs.speed)
    msg.twist.twist.angular.z = float(obs.yaw_rate)
    return msg


def _transform(
    parent: str, child: str, stamp: Time, xyz: tuple[float, float, float], quat: tuple[float, float, float, float]
) -> TransformStamped:
    t = TransformStamped()
    t.header.stamp = stamp
    t.header.frame_id, t.child_frame_id = parent, child
    t.transform.translation.x, t.transform.translation.y, t.transform.translation.z = map(float, xyz)
    r = t.transform.rotation
    r.x, r.y, r.z, r.w = map(float, quat)
    return t


def tf_msg(obs: Observation, stamp: Time) -> TFMessage:
    """/tf of one frame: map -> odom (identity: the simulator's odometry does not drift) and
    odom -> base_link (the car's pose; base_link is the car's centre on the road)."""
    return TFMessage(
        transforms=[
            _transform(MAP_FRAME, ODOM_FRAME, stamp, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)),
            _transform(ODOM_FRAME, BASE_FRAME, stamp, (obs.x, obs.y, 0.0), _yaw_quat(obs.yaw)),
        ]
    )


def tf_static_msg(cam: CameraConfig, stamp: Time) -> TFMessage:
    """/tf_static: base_link -> camera_link (the driver-seat mount, pitched down by the
    camera's pitch) -> camera_optical. The RGB, depth and semantic images are one render
    from one viewpoint, so all three are in camera_optical."""
    half = math.radians(-cam.pitch_deg) / 2  # a negative pitch looks down: a positive turn about y
    return TFMessage(
        transforms=[
            _transform(
                BASE_FRAME,
                CAMERA_LINK,
                stamp,
                (cam.mount_forward, cam.mount_left, cam.mount_height),
                (0.0, math.sin(half), 0.0, math.cos(half)),
            ),
            _transform(CAMERA_LINK, CAMERA_FRAME, stamp, (0.0, 0.0, 0.0), OPTICAL_ROTATION),
        ]
    )


def odometry_pose(msg: Odometry) -> tuple[float, float, float, float]:
    """(x, y, yaw, speed) from an odometry message."""
    p = msg.pose.pose
    yaw = 2.0 * math.atan2(p.orientation.z, p.orientation.w)
    return p.position.x, p.position.y, yaw, msg.twist.twist.linear.x


def imu_msg(obs: Observation, stamp: Time) -> Imu:
    msg = Imu()
    msg.header.stamp = stamp
    msg.header.frame_id = BASE_FRAME
    q = _yaw_quat(obs.yaw)  # compass: orientation of base_link in the (ENU) map frame
    msg.orientation.x, msg.orientation.y, msg.orientation.z, msg.orientation.w = q
    msg.angular_velocity.z = float(obs.yaw_rate)
    msg.linear_acceleration.x = float(obs.accel_long)
    msg.linear_acceleration.y = float(obs.accel_lat)
    msg.linear_acceleration.z = 9.81
    return msg


def gnss_msg(obs: Observation, stamp: Time, noise_m: float) -> NavSatFix:
    msg = NavSatFix()
    msg.header.stamp = stamp
    msg.header.frame_id = BASE_FRAME
    msg.status.status = NavSatStatus.STATUS_FIX
    msg.status.service = NavSatStatus.SERVICE_GPS
    msg.latitude, msg.longitude, msg.altitude = obs.gnss
    var = max(noise_m, 0.01) ** 2
    msg.position_covariance = [var, 0.0, 0.0, 0.0, var, 0.0, 0.0, 0.0, var]
    msg.position_covariance_type = NavSatFix.COVARIANCE_TYPE_DIAGONAL_KNOWN
    return msg


def ground_truth_msg(obs: Observation, stamp: Time) -> GroundTruth:
    """The auxiliary heads' labels and the visible buildings of a frame."""
    nan = float("nan")
    tl, sl, ss = obs.traffic_light, obs.speed_limit_sign, obs.stop_sign
    msg = GroundTruth()
    msg.header.stamp = stamp
    msg.light_present, msg.light_id = tl is not None, int(tl.id) if tl else -1
    msg.light_state, msg.light_distance_m = (tl.state, float(tl.distance_m)) if tl else ("none", nan)
    msg.speed_limit_kmh = int(obs.speed_limit_kmh)
    msg.limit_sign_present, msg.limit_sign_kmh = sl is not None, int(sl.value) if sl else 0
    msg.limit_sign_distance_m = float(sl.distance_m) if sl else nan
    msg.stop_sign_present, msg.stop_sign_id = ss is not None, int(ss.id) if ss else -1
    msg.stop_sign_distance_m = float(ss.distance_m) if ss else nan
    msg.lane_id = int(obs.lane_id) if obs.lane_id is not None else -1
    msg.visible_buildings = [
        VisibleBuilding(id=int(v.id), description=v.description, pixels=int(v.pixels), distance_m=float(v.distance_m))
        for v in obs.visible_buildings
    ]
    return msg


def parse_ground_truth(msg: Any) -> dict[str, dict[str, str]]:
    """sim/ground_truth as named key/value groups of strings: traffic_light (present, id,
    state, distance_m), speed_limit (in_force_kmh, sign_present, sign_value_kmh,
    sign_distance_m), stop_sign (present, id, distance_m), lane (lane_id),
    visible_buildings (id: 'description;pixels;distance_m'). This is the form the topic had
    as a DiagnosticArray, which bags recorded before GroundTruth still carry; both read the
    same, with the same formatting (distances to 2 decimals, "nan" where there is none),
    so every reader (the expert, the benchmark, the dataset's labels) is unchanged."""
    if hasattr(msg, "status"):
        return {s.name: {kv.key: kv.value for kv in s.values} for s in msg.status}

    def dist(present: bool, v: float) -> str:
        return f"{v:.2f}" if present else "nan"

    return {
        "traffic_light": {
            "present": str(int(msg.light_present)),
            "id": str(msg.light_id),
            "state": msg.light_state,
            "distance_m": dist(msg.light_present, msg.light_distance_m),
        },
        "speed_limit": {
            "in_force_kmh": str(msg.speed_limit_kmh),
            "sign_present": str(int(msg.limit_sign_present)),
            "sign_value_kmh": str(msg.limit_sign_kmh),
            "sign_distance_m": dist(msg.limit_sign_present, msg.limit_sign_distance_m),
        },
        "stop_sign": {
            "present": str(int(msg.stop_sign_present)),
            "id": str(msg.stop_sign_id),
            "distance_m": dist(msg.stop_sign_present, msg.stop_sign_distance_m),
        },
        "lane": {"lane_id": str(msg.lane_id)},
        "visible_buildings": {str(v.id): f"{v.description};{v.pixels};{v.distance_m:.2f}" for v in msg.visible_buildings},
    }


def events_msg(obs: Observation, stamp: Time, extra: dict[str, int] | None = None) -> SimEvents:
    """This frame's events after the episode's running counters (`extra`: the node's own,
    stale_controls)."""
    msg = SimEvents()
    msg.header.stamp = stamp
    for name, value in vars(obs.counters).items():
        setattr(msg, name, float(value) if name == "distance_m" else int(value))
    for name, value in (extra or {}).items():
        setattr(msg, name, int(value))
    msg.events = [SimEvent(kind=ev.kind, detail=ev.detail, frame=int(ev.frame)) for ev in obs.events]
    return msg


def event_counters(msg: SimEvents) -> dict[str, float]:
    """The counters of a sim/events message by name (distance_m a float, the rest ints)."""
    names = [f for f in msg.get_fields_and_field_types() if f not in ("header", "events")]
    return {n: getattr(msg, n) for n in names}


def expert_command_fields(msg: Any) -> dict[str, Any]:
    """expert/command by the topic's historic key names (command, id, goal_forward,
    goal_left, steer, throttle, brake, target_speed, reason, remaining_m, done,
    noise_active, lateral_m, heading_error): from an ExpertCommand (rclpy's or a bag
    reader's, numbers as numbers), or from the DiagnosticArray that bags recorded before
    it carry (values as strings); {} for an empty DiagnosticArray."""
    if hasattr(msg, "status"):
        if not msg.status:
            return {}
        st = msg.status[0]
        return {"command": st.message, **{kv.key: kv.value for kv in st.values}}
    return {
        "command": msg.command,
        "id": int(msg.command_id),
        "goal_forward": float(msg.goal_forward),
        "goal_left": float(msg.goal_left),
        "steer": float(msg.steer),
        "throttle": float(msg.throttle),
        "brake": float(msg.brake),
        "target_speed": float(msg.target_speed),
        "reason": msg.reason,
        "remaining_m": float(msg.remaining_m),
        "done": int(msg.done),
        "noise_active": int(msg.noise_active),
        "lateral_m": float(msg.lateral_m),
        "heading_error": float(msg.heading_error),
    }


def control_msg(steer: float, throttle: float, brake: float, stamp: Time) -> VehicleControl:
    """vehicle/control: steer (-1..1, + left), throttle (0..1), brake (0..1), stamped with
    the frame it answers."""
    msg = VehicleControl()
    msg.header.stamp = stamp
    msg.header.frame_id = BASE_FRAME
    msg.steer, msg.throttle, msg.brake = float(steer), float(throttle), float(brake)
    return msg


def parse_control(msg: VehicleControl) -> tuple[float, float, float]:
    """(steer, throttle, brake) of a vehicle/control; the simulator clamps the range and
    brakes on a value that is not finite (TownEnv.step)."""
    return float(msg.steer), float(msg.throttle), float(msg.brake)


def npc_poses_msg(obs: Observation, stamp: Time) -> PoseArray:
    """Privileged NPC poses for the expert (position.z carries the NPC's speed in m/s)."""
    msg = PoseArray()
    msg.header.stamp = stamp
    msg.header.frame_id = MAP_FRAME
    for x, y, yaw, v in obs.npcs:
        p = Pose()
        p.position.x, p.position.y, p.position.z = float(x), float(y), float(v)
        p.orientation.z, p.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
        msg.poses.append(p)
    return msg


def parse_npc_poses(msg: PoseArray) -> list[tuple[float, float, float, float]]:
    return [(p.position.x, p.position.y, 2.0 * math.atan2(p.orientation.z, p.orientation.w), p.position.z) for p in msg.poses]
