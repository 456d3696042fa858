"""Writing episodes into ROS 2 bags with `rosbags`, and the CDR details both sides need.

A bag is written under `<out>/.partial/<name>/` and renamed to `<out>/<name>/` only
when complete (os.rename is atomic), so an interrupted run never leaves a half bag that
looks whole. Messages arrive serialized and are written as they came, except camera
images, which are re-encoded as sensor_msgs/CompressedImage (PNG, lossless: RGB as is,
class ids as 8-bit) on `<topic>/compressed`, and depth as image_transport's
compressedDepth (16-bit millimetres, 0 for sky / beyond 65.5 m) on
`<topic>/compressedDepth`, as image_transport names them.
"""

from __future__ import annotations

import json
import os
import shutil
import struct
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import Writer
from rosbags.rosbag2.enums import StoragePlugin
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from sdv_base.ros_graph import EVENTS, INSTRUCTION, LATCHED, RELIABLE, SENSOR

# the message packages sdv builds (interfaces/), read from their installed .msg files so
# the writer embeds their definitions and any reader of the bag can decode them
OWN_INTERFACES = ("sdv_interfaces",)


def interface_share(pkg: str) -> Path | None:
    """Where a built message package keeps its .msg files: its Python module lies in
    <prefix>/lib/pythonX.Y/site-packages/<pkg>, its share/ in <prefix>/share/<pkg> (the
    venv, a colcon install space or /opt/ros/<distro> alike; AMENT_PREFIX_PATH is not set
    in a plain venv)."""
    import importlib.util

    spec = importlib.util.find_spec(pkg)
    if spec is None or not spec.submodule_search_locations:
        return None
    share = Path(next(iter(spec.submodule_search_locations))).parents[3] / "share" / pkg
    return share if (share / "msg").is_dir() else None


def _typestore() -> Any:
    store = get_typestore(Stores.ROS2_JAZZY)
    types: dict[str, Any] = {}
    for pkg in OWN_INTERFACES:
        share = interface_share(pkg)
        if share is None:
            continue  # not built: bags of its types cannot be written (the writer says so)
        for f in sorted((share / "msg").glob("*.msg")):
            types.update(get_types_from_msg(f.read_text(), f"{pkg}/msg/{f.stem}"))
    store.register(types)
    return store


TYPESTORE = _typestore()
EPISODE_FILE = "episode.json"
SUMS_FILE = "SHA256SUMS"  # `sha256sum -c SHA256SUMS` in the bag folder checks it too
SEALED_KEY = "sealed"
PARTIAL_DIR = ".partial"
LEGACY_DEPTH_FORMAT = "16UC1; png; depth_mm"  # sdv's own, before image_transport's compressedDepth
DEPTH_FORMAT = "16UC1; compressedDepth png"
# compressed_depth_image_transport's ConfigHeader before the PNG: int32 format (INV_DEPTH,
# 0) and two float32 quantisation parameters, unused for a 16-bit depth image
DEPTH_HEADER = struct.pack("<iff", 0, 0.0, 0.0)

# The topics sdv records, with their types; images are stored compressed.
RECORDED_TOPICS: dict[str, str] = {
    "camera/rgb/image_raw": "sensor_msgs/msg/Image",
    "camera/depth/image_raw": "sensor_msgs/msg/Image",
    "camera/semantic/image_raw": "sensor_msgs/msg/Image",
    "camera/camera_info": "sensor_msgs/msg/CameraInfo",
    "vehicle/odometry": "nav_msgs/msg/Odometry",
    "vehicle/imu": "sensor_msgs/msg/Imu",
    "vehicle/gnss": "sensor_msgs/msg/NavSatFix",
    "vehicle/control": "sdv_interfaces/msg/VehicleControl",
    "sim/ground_truth": "sdv_interfaces/msg/GroundTruth",
    "sim/events": "sdv_interfaces/msg/SimEvents",
    "expert/command": "sdv_interfaces/msg/ExpertCommand",
    "instruction/text": "std_msgs/msg/String",
    "sim/town": "std_msgs/msg/String",
    "/tf": "tf2_msgs/msg/TFMessage",
    "/tf_static": "tf2_msgs/msg/TFMessage",
    "/clock": "rosgraph_msgs/msg/Clock",
}
IMAGE_TOPICS = ("camera/rgb/image_raw", "camera/depth/image_raw", "camera/semantic/image_raw")
# topics whose publishers latch (transient local): a replay must offer them the same way
LATCHED_TOPICS = ("instruction/text", "sim/town", "/tf_static")
SENSOR_TOPICS = IMAGE_TOPICS + ("camera/camera_info", "vehicle/imu", "vehicle/gnss")
PER_FRAME_TOPICS = (
    "camera/rgb/image_raw",
    "camera/depth/image_raw",
    "camera/semantic/image_raw",
    "vehicle/odometry",
    "sim/ground_truth",
    "expert/command",
)


def _bag_qos(profile: Any) -> Qos:
    """An rclpy QoSProfile as rosbag2 records a publisher's offered QoS (the rmw enums
    have the same numbers in both)."""
    never = QosTime(sec=0x7FFFFFFF, nsec=0xFFFFFFFF)  # rmw's "infinite" duration
    return Qos(
        history=QosHistory(int(profile.history)),
        depth=int(profile.depth),
        reliability=QosReliability(int(profile.reliability)),
        durability=QosDurability(int(profile.durability)),
        deadline=never,
        lifespan=never,
        liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=never,
        avoid_ros_namespace_conventions=False,
    )


def offered_qos(topic: str, sensor_reliable: bool = False) -> Qos:
    """The QoS sdv's publisher of `topic` offers (sdv_base.ros_graph is the contract):
    what `ros2 bag play` must offer again for every subscriber to match as it did live."""
    if topic == "instruction/text":
        profile = INSTRUCTION
    elif topic in LATCHED_TOPICS:
        profile = LATCHED
    elif topic in SENSOR_TOPICS:
        profile = RELIABLE if sensor_reliable else SENSOR
    elif topic in ("sim/events", "/tf"):
        profile = EVENTS
    else:
        profile = RELIABLE
    return _bag_qos(profile)


def stored_topic(topic: str, compress: bool) -> str:
    """The name a topic is stored under: absolute, as rosbag2 writes it, and a compressed
    image under image_transport's name for its transport (`/camera/rgb/image_raw/compressed`,
    `/camera/depth/image_raw/compressedDepth`), as `ros2 bag record` of an image_transport
    publisher would store it."""
    if compress and topic in IMAGE_TOPICS:
        topic += "/compressedDepth" if topic == "camera/depth/image_raw" else "/compressed"
    return "/" + topic.lstrip("/")


def image_of(stored: str) -> str | None:
    """The camera ('rgb', 'depth', 'semantic') whose compressed frames a stored topic holds,
    under today's names or those of bags recorded before them (`camera/rgb/compressed`);
    None for any other topic."""
    parts = stored.strip("/").split("/")
    if len(parts) >= 3 and parts[0] == "camera" and parts[-1] in ("compressed", "compressedDepth"):
        if parts[1:-1] in (
            ["rgb"],
            ["depth"],
            ["semantic"],
            ["rgb", "image_raw"],
            ["depth", "image_raw"],
            ["semantic", "image_raw"],
        ):
            return parts[1]
    return None


def topic_of(conn: Any) -> str:
    """A stored connection's topic as sdv names it (relative): bags written before sdv
    stored absolute names, and bags from `ros2 bag record`, read the same."""
    return conn.topic.lstrip("/")


def header_stamp_ns(raw: bytes, offset: int = 4) -> int:
    """Stamp of a serialized message whose first field is a std_msgs/Header (or a
    builtin_interfaces/Time, as rosgraph_msgs/Clock); `offset` 8 reads the first element
    of a leading sequence of stamped messages (tf2_msgs/TFMessage)."""
    little = raw[1] == 1
    sec, nsec = struct.unpack("<iI" if little else ">iI", bytes(raw[offset : offset + 8]))
    return sec * 1_000_000_000 + nsec


def compress_image(raw: bytes) -> bytes:
    """Serialized sensor_msgs/Image to serialized sensor_msgs/CompressedImage (PNG)."""
    img: Any = TYPESTORE.deserialize_cdr(bytes(raw), "sensor_msgs/msg/Image")
    h, w, enc = img.height, img.width, img.encoding
    data = np.asarray(img.data, np.uint8)
    if enc == "rgb8":
        arr = cv2.cvtColor(data.reshape(h, w, 3), cv2.COLOR_RGB2BGR)
        fmt = "rgb8; png compressed bgr8"
    elif enc == "mono8":
        arr, fmt = data.reshape(h, w), "mono8; png compressed mono8"
    elif enc == "32FC1":
        # millimetres in 16 bits (REP 118), 0 where nothing is measured: sky, or beyond 65.5 m
        d = data.view(np.float32).reshape(h, w)
        arr = np.where(np.isfinite(d) & (d < 65.5), np.maximum(np.round(d * 1000.0), 1), 0).astype(np.uint16)
        fmt = DEPTH_FORMAT
    else:
        raise ValueError(f"cannot compress image encoding {enc!r}")
    ok, buf = cv2.imencode(".png", arr, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise ValueError("PNG encoding failed")
    payload = (DEPTH_HEADER if fmt == DEPTH_FORMAT else b"") + buf.tobytes()
    Msg = TYPESTORE.types["sensor_msgs/msg/CompressedImage"]
    msg = Msg(header=img.header, format=fmt, data=np.frombuffer(payload, np.uint8))
    return bytes(TYPESTORE.serialize_cdr(msg, "sensor_msgs/msg/CompressedImage"))


def decompress_image(msg: Any) -> np.ndarray:
    """A deserialized CompressedImage back to RGB (H,W,3) uint8, ids (H,W) uint8 or depth (H,W) float32 m."""
    buf = np.asarray(msg.data, np.uint8)
    depth = "compressedDepth" in msg.format
    if depth:  # image_transport's compressedDepth: a 12-byte ConfigHeader, then the PNG
        if not msg.format.startswith("16UC1"):
            raise ValueError(f"unsupported depth format {msg.format!r}; sdv writes {DEPTH_FORMAT!r}")
        buf = buf[len(DEPTH_HEADER) :]
    arr = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    if arr is None:
        raise ValueError(f"cannot decode compressed image ({msg.format})")
    if msg.format.startswith("rgb8"):
        return cv2.cvtColor(arr, cv2.COLOR_BGR2RGB)
    if depth or msg.format == LEGACY_DEPTH_FORMAT:
        d = arr.astype(np.float32) / 1000.0
        d[arr == (0 if depth else 65535)] = np.inf
        return d
    return arr


class EpisodeBagWriter:
    """One episode, one bag; complete only after `finish`."""

    def __init__(
        self, out_dir: str, name: str, storage: str = "mcap", compress_images: bool = True, sensor_reliable: bool = False
    ):
        if storage not in ("mcap", "sqlite3"):
            raise ValueError(f"unknown bag storage {storage!r}; choose mcap or sqlite3")
        self.out_dir, self.name, self.compress = Path(out_dir), name, compress_images
        self.sensor_reliable = sensor_reliable
        self.final = self.out_dir / name
        self.partial = self.out_dir / PARTIAL_DIR / name
        if self.final.exists():
            raise FileExistsError(f"bag {self.final} already exists")
        self.partial.parent.mkdir(parents=True, exist_ok=True)
        if self.partial.exists():
            shutil.rmtree(self.partial)
        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        self.writer = Writer(self.partial, version=9, storage_plugin=plugin)
        self.writer.open()
        self.connections: dict[str, Any] = {}
        self.counts: dict[str, int] = {}
        self.bytes = 0
        self.duplicates = 0  # frames offered again (same stamp, same topic), written once
        self._last_stamp: dict[str, int] = {}

    def write(self, topic: str, raw: bytes, t_ns: int | None = None) -> None:
        msgtype = RECORDED_TOPICS.get(topic)
        if msgtype is None:
            raise KeyError(f"topic {topic} is not recordable")
        raw = bytes(raw)
        if t_ns is None:
            t_ns = header_stamp_ns(raw, 8 if msgtype == "tf2_msgs/msg/TFMessage" else 4)
            # town_sim offers a frame again (same stamp) until a controller answers the
            # first one of an episode: a bag holds each frame of a topic once, so its
            # message counts are the frames, whatever the timing
            if self._last_stamp.get(topic) == t_ns:
                self.duplicates += 1
                return
            self._last_stamp[topic] = t_ns
        if self.compress and topic in IMAGE_TOPICS:
            raw, msgtype = compress_image(raw), "sensor_msgs/msg/CompressedImage"
        name = stored_topic(topic, self.compress)
        if name not in self.connections:
            if msgtype not in TYPESTORE.fielddefs:
                raise KeyError(f"{msgtype} is not known to the bag writer (run ./run.sh to build interfaces/)")
            self.connections[name] = self.writer.add_connection(
                name, msgtype, typestore=TYPESTORE, offered_qos_profiles=[offered_qos(topic, self.sensor_reliable)]
            )
        self.writer.write(self.connections[name], int(t_ns), raw)
        self.counts[name.lstrip("/")] = self.counts.get(name.lstrip("/"), 0) + 1
        self.bytes += len(raw)

    def finish(self, metadata: dict) -> Path:
        self.writer.set_custom_data("sdv_episode", json.dumps(metadata))
        self.writer.close()
        # the writer names itself where rosbag2 names the distribution (`ros2 bag info` shows it)
        meta = self.partial / "metadata.yaml"
        meta.write_text(meta.read_text().replace("ros_distro: rosbags", "ros_distro: jazzy"))
        # sealed: the writer's MCAP chunks carry no CRC, so every file of the bag gets a
        # sha256 in SHA256SUMS; a reader trusts the bag only while they all match
        metadata = dict(metadata, **{SEALED_KEY: True})
        with open(self.partial / EPISODE_FILE, "w") as f:
            json.dump(metadata, f, indent=1)
        write_sums(self.partial)
        os.rename(self.partial, self.final)
        return self.final

    def abort(self) -> None:
        try:
            self.writer.close()
        except Exception:  # noqa: BLE001 - the bag is being thrown away
            pass
        shutil.rmtree(self.partial, ignore_errors=True)


def bag_size(path: Path) -> int:
    return sum(f.stat().st_size for f in Path(path).rglob("*") if f.is_file())


class BagIntegrityError(Exception):
    """A bag whose contents disagree with what its episode.json says was recorded."""


def verify_counts(bag: Path, counts: dict[str, int]) -> None:
    """Refuse a bag whose per-topic message counts differ from `message_counts` of its
    episode.json. The writer's MCAP chunks carry no CRC, and the reader skips a damaged
    stretch and reads on, so a bag with garbage in the middle would otherwise load as a
    shorter episode; the recorder's own counts are the check."""
    import json

    meta_path = Path(bag) / EPISODE_FILE
    try:
        want = json.loads(meta_path.read_text()).get("message_counts")
    except (OSError, ValueError):
        return  # the callers report a missing or unreadable episode.json themselves
    if not want:
        return
    diff = {t: (counts.get(t, 0), n) for t, n in want.items() if counts.get(t, 0) != n}
    if diff:
        t, (got, n) = next(iter(diff.items()))
        raise BagIntegrityError(
            f"damaged: {t} has {got} messages, episode.json recorded {n}"
            + (f" ({len(diff) - 1} more topics differ)" if len(diff) > 1 else "")
        )


def file_digests(bag: Path) -> dict[str, str]:
    """sha256 of every file of a bag folder but the SHA256SUMS that lists them."""
    import hashlib

    out = {}
    for p in sorted(Path(bag).iterdir()):
        if p.is_file() and p.name != SUMS_FILE:
            h = hashlib.sha256()
            with open(p, "rb") as f:
                for block in iter(lambda: f.read(1 << 20), b""):
                    h.update(block)
            out[p.name] = h.hexdigest()
    return out


def write_sums(bag: Path) -> None:
    text = "".join(f"{d}  {n}\n" for n, d in file_digests(bag).items())
    tmp = Path(bag) / f".{SUMS_FILE}.tmp"
    tmp.write_text(text)
    os.replace(tmp, Path(bag) / SUMS_FILE)


def verify_checksums(bag: Path) -> bool:
    """True when the bag is sealed (a SHA256SUMS covering every file, episode.json
    included) and every file matches; False for a bag recorded before bags were sealed
    (the callers then read it through instead); BagIntegrityError naming the first file
    that differs, is missing or was added, or a seal that is missing or malformed."""
    bag = Path(bag)
    sums = bag / SUMS_FILE
    if not sums.exists():
        try:
            sealed = json.loads((bag / EPISODE_FILE).read_text()).get(SEALED_KEY)
        except (OSError, ValueError, AttributeError):
            return False  # the callers report a missing or unreadable episode.json themselves
        if sealed:
            raise BagIntegrityError(f"damaged: {SUMS_FILE} is missing from a sealed bag")
        return False
    want: dict[str, str] = {}
    try:
        text = sums.read_text()
        for line in text.split("\n")[:-1]:
            digest, name = line.split("  ", 1)
            if len(digest) != 64 or any(c not in "0123456789abcdef" for c in digest) or "/" in name:
                raise ValueError(line)
            want[name] = digest
        # the seal byte for byte as write_sums writes it: a flipped byte that a looser reading
        # would forgive (a newline become a vertical tab) still means the bag was touched
        if text != "".join(f"{d}  {n}\n" for n, d in want.items()):
            raise ValueError(text[-80:])
    except (OSError, ValueError, UnicodeDecodeError):
        raise BagIntegrityError(f"damaged: {SUMS_FILE} is malformed") from None
    got = file_digests(bag)
    for name, digest in want.items():
        if name not in got:
            raise BagIntegrityError(f"damaged: {name} is missing")
        if got[name] != digest:
            raise BagIntegrityError(f"damaged: {name} does not match its sha256 in {SUMS_FILE}")
    extra = sorted(set(got) - set(want))
    if extra or not want:
        raise BagIntegrityError(f"damaged: {extra[0] if extra else 'every file'} is not in {SUMS_FILE}")
    return True


def seal(bag: Path) -> None:
    """Seal a bag recorded before bags were sealed (after sdv-dataset-stats --check
    --seal has read it through): episode.json marked sealed, then its SHA256SUMS."""
    meta_path = Path(bag) / EPISODE_FILE
    meta = json.loads(meta_path.read_text())
    meta[SEALED_KEY] = True
    tmp = meta_path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(meta, indent=1))
    os.replace(tmp, meta_path)
    write_sums(bag)


def count_messages(bag: Path) -> dict[str, int]:
    """Messages per topic, read through the whole bag (raw, nothing deserialised)."""
    from rosbags.highlevel import AnyReader

    counts: dict[str, int] = {}
    with AnyReader([Path(bag)]) as reader:
        for conn, _, _ in reader.messages():
            counts[topic_of(conn)] = counts.get(topic_of(conn), 0) + 1
    return counts


def verify_bag(bag: Path) -> int:
    """Read a whole bag the way a consumer would (every message deserialised, every
    compressed image decoded) and check the counts against episode.json; the number of
    messages, or BagIntegrityError naming the first problem. For tools that publish a bag
    (sdv-replay) and must not publish part of a damaged one."""
    from rosbags.highlevel import AnyReader

    verify_checksums(bag)
    counts: dict[str, int] = {}
    try:
        with AnyReader([Path(bag)]) as reader:
            for conn, _t, raw in reader.messages():
                msg = reader.deserialize(raw, conn.msgtype)
                if image_of(conn.topic):
                    decompress_image(msg)
                counts[topic_of(conn)] = counts.get(topic_of(conn), 0) + 1
    except BagIntegrityError:
        raise
    except Exception as exc:  # noqa: BLE001 - rosbags, CDR and image decoding raise many kinds
        raise BagIntegrityError(f"damaged: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}") from None
    verify_counts(bag, counts)
    return sum(counts.values())
