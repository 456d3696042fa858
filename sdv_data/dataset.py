"""The training dataset: a torch Dataset over a folder of episode bags.

Each frame's messages are matched by header stamp (camera images, odometry, ground
truth and the expert's command must all be there; re-offered duplicates of a stamp
count once). Decoding PNG frames out of MCAP is far slower than a training step, so the
first use of a bag decodes it once into a cache of memory-mapped .npy arrays under
`<root>/.cache/` (keyed by the bag file's size and mtime; the bags stay the dataset).
A bag that cannot be read is reported with its path and the reason and skipped;
nothing else is lost. Splits follow the town seed (sdv_sim.splits).
"""

from __future__ import annotations

import fcntl
import json
import logging
import math
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from sdv_sim.ros_io import expert_command_fields, parse_ground_truth
from sdv_sim.splits import split_of

from .bag_io import EPISODE_FILE, BagIntegrityError, decompress_image, image_of, topic_of, verify_checksums, verify_counts

log = logging.getLogger("sdv.dataset")
CACHE_VERSION = 2
LIGHT_STATES = {"none": 0, "red": 1, "yellow": 2, "green": 3}
LABEL_FIELDS = (
    "stamp_ns",
    "speed",
    "steer",
    "throttle",
    "brake",
    "exec_steer",
    "exec_throttle",
    "exec_brake",
    "command",
    "tl_present",
    "tl_state",
    "tl_distance",
    "sl_present",
    "sl_value",
    "speed_limit",
    "stop_present",
    "noise_active",
)
POSE_FIELDS = ("x", "y", "yaw")  # the car's pose per frame (odometry, map frame): goal-conditioned baselines


class BagError(Exception):
    pass


def _fnum(v: str | float) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


def control_of(msg: Any) -> tuple[float, float, float]:
    return float(msg.steer), float(msg.throttle), float(msg.brake)


def _pose(msg: Any) -> tuple[float, float, float]:
    p = msg.pose.pose
    return p.position.x, p.position.y, 2.0 * math.atan2(p.orientation.z, p.orientation.w)


def decode_poses(bag: Path, stamps: np.ndarray) -> dict[str, np.ndarray]:
    """x, y, yaw of the given frames from the bag's odometry alone (cheap: no images), for
    caches written before poses were kept."""
    from rosbags.highlevel import AnyReader

    poses: dict[int, tuple[float, float, float]] = {}
    try:
        with AnyReader([bag]) as reader:
            cons = [c for c in reader.connections if topic_of(c) == "vehicle/odometry"]
            for conn, _, raw in reader.messages(connections=cons):
                msg: Any = reader.deserialize(raw, conn.msgtype)
                poses[msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec] = _pose(msg)
    except Exception as exc:  # noqa: BLE001 - rosbags raises several kinds on damaged files
        raise BagError(f"{type(exc).__name__}: {exc}") from None
    missing = [int(s) for s in stamps if int(s) not in poses]
    if missing:
        raise BagError(f"{len(missing)} cached frames have no odometry in the bag (first stamp {missing[0]})")
    a = np.asarray([poses[int(s)] for s in stamps], np.float64).reshape(-1, 3)
    return {k: a[:, i] for i, k in enumerate(POSE_FIELDS)}


MMAP_MIN_BYTES = 1 << 20


def _load(path: Path) -> np.ndarray:
    """Images memory-mapped, the small per-frame arrays read into memory: every memmap
    holds a file descriptor, and 25 arrays for each of 817 episodes ran past the 20,000
    open files a process may hold."""
    if path.stat().st_size >= MMAP_MIN_BYTES:
        return np.load(path, mmap_mode="r")
    return np.load(path)


def decode_bag(bag: Path) -> tuple[dict[str, np.ndarray], dict]:
    """All complete frames of one bag: arrays and episode metadata."""
    from rosbags.highlevel import AnyReader

    meta_path = bag / EPISODE_FILE
    if not meta_path.exists():
        raise BagError("no episode.json (not a complete sdv episode bag)")
    meta = json.loads(meta_path.read_text())
    try:
        # a sealed bag is used only when every file matches its checksum (a byte flip in
        # a message would otherwise decode to a wrong value); an older bag is read through
        verify_checksums(bag)
    except BagIntegrityError as exc:
        raise BagError(str(exc)) from None
    frames: dict[int, dict] = {}
    counts: dict[str, int] = {}
    instruction = meta.get("instruction", {}).get("text", "")
    try:
        with AnyReader([bag]) as reader:
            for conn, _t, raw in reader.messages():
                topic = topic_of(conn)
                counts[topic] = counts.get(topic, 0) + 1
                if topic == "instruction/text":
                    text: Any = reader.deserialize(raw, conn.msgtype)
                    instruction = text.data
                    continue
                camera = image_of(topic)
                if camera is None and topic not in (
                    "vehicle/odometry",
                    "sim/ground_truth",
                    "expert/command",
                    "vehicle/control",
                ):
                    continue
                msg: Any = reader.deserialize(raw, conn.msgtype)
                stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
                f = frames.setdefault(stamp, {})
                if camera is not None:
                    f[camera] = decompress_image(msg)
                elif topic == "vehicle/odometry":
                    f["speed"] = msg.twist.twist.linear.x
                    f["pose"] = _pose(msg)
                elif topic == "vehicle/control":
                    # sensor_msgs/Joy axes [steer, throttle, brake] in bags before sdv_interfaces
                    f["exec"] = tuple(float(a) for a in msg.axes[:3]) if hasattr(msg, "axes") else control_of(msg)
                elif topic == "sim/ground_truth":
                    f["gt"] = parse_ground_truth(msg)  # a GroundTruth, or a DiagnosticArray in older bags
                else:
                    f["cmd"] = expert_command_fields(msg)  # an ExpertCommand, or a DiagnosticArray in older bags
    except Exception as exc:  # noqa: BLE001 - rosbags raises several kinds on damaged files
        raise BagError(f"{type(exc).__name__}: {exc}") from None
    try:
        verify_counts(bag, counts)
    except BagIntegrityError as exc:
        raise BagError(str(exc)) from None
    need = ("rgb", "depth", "semantic", "speed", "gt", "cmd")
    stamps = sorted(s for s, f in frames.items() if all(k in f for k in need))
    if not stamps:
        raise BagError("no complete frame (camera, odometry, ground truth and expert command with one stamp)")
    rgb = np.stack([frames[s]["rgb"] for s in stamps])
    sem = np.stack([frames[s]["semantic"] for s in stamps])
    depth = np.stack([frames[s]["depth"] for s in stamps]).astype(np.float16)
    lab: dict[str, list] = {k: [] for k in LABEL_FIELDS}
    for s in stamps:
        f = frames[s]
        tl, sl, ss, cmd = f["gt"]["traffic_light"], f["gt"]["speed_limit"], f["gt"]["stop_sign"], f["cmd"]
        ex = f.get("exec", (np.nan, np.nan, np.nan))
        for k, v in (
            ("stamp_ns", s),
            ("speed", f["speed"]),
            ("steer", _fnum(cmd["steer"])),
            ("throttle", _fnum(cmd["throttle"])),
            ("brake", _fnum(cmd["brake"])),
            ("exec_steer", ex[0]),
            ("exec_throttle", ex[1]),
            ("exec_brake", ex[2]),
            ("command", int(cmd["id"])),
            ("tl_present", int(tl["present"])),
            ("tl_state", LIGHT_STATES.get(tl["state"], 0)),
            ("tl_distance", _fnum(tl["distance_m"])),
            ("sl_present", int(sl["sign_present"])),
            ("sl_value", int(sl["sign_value_kmh"])),
            ("speed_limit", int(sl["in_force_kmh"])),
            ("stop_present", int(ss["present"])),
            ("noise_active", int(cmd.get("noise_active", "0"))),
        ):
            lab[k].append(v)
    arrays = {"rgb": rgb, "semantic": sem, "depth": depth}
    arrays.update({k: np.asarray(v) for k, v in lab.items()})
    pose = np.asarray([frames[s]["pose"] for s in stamps], np.float64)
    arrays.update({k: pose[:, i] for i, k in enumerate(POSE_FIELDS)})
    meta["instruction_text"] = instruction
    return arrays, meta


@dataclass
class _Episode:
    name: str
    meta: dict
    n: int
    arrays: dict[str, np.ndarray]


class BagDataset(Dataset):
    """Frames of every readable episode bag under `root`, a folder or a list of folders
    (collections made at different times), optionally of one split.

    An item is a dict: rgb (3, H, W) uint8, semantic (H, W) int64, depth (H, W) float32
    metres (inf = far), the scalar labels of LABEL_FIELDS, and instruction (str), episode
    (str), frame (int).
    """

    def __init__(
        self,
        root: str | Path | list,
        split: str | None = None,
        families: list[str] | None = None,
        cache_dir: str | Path | None = None,
        progress: bool = False,
    ):
        roots = [Path(r) for r in root] if isinstance(root, (list, tuple)) else [Path(root)]
        for r in roots:
            if not r.is_dir():
                raise FileNotFoundError(f"dataset folder {r} does not exist")
        self.root = roots[0]
        # each folder keeps its own cache (a collection added later reuses the first's)
        self._caches = {r: Path(cache_dir) if cache_dir else r / ".cache" for r in roots}
        self.cache = self._caches[self.root]
        self.skipped: list[tuple[str, str]] = []
        self.episodes: list[_Episode] = []
        bags = [p for r in roots for p in sorted(r.iterdir()) if p.is_dir() and not p.name.startswith(".")]
        it = bags
        if progress:
            from tqdm import tqdm

            it = tqdm(bags, desc="index", unit="bag")
        for bag in it:
            try:
                meta = json.loads((bag / EPISODE_FILE).read_text())
            except (OSError, ValueError) as exc:
                self._skip(bag, f"unreadable episode.json: {exc}")
                continue
            town = meta.get("town", {})
            if split is not None and split_of(int(town.get("seed", -1))) != split:
                continue
            if families is not None and town.get("family") not in families:
                continue
            try:
                arrays, meta = self._cached(bag)
            except BagError as exc:
                self._skip(bag, str(exc))
                continue
            self.episodes.append(_Episode(bag.name, meta, len(arrays["stamp_ns"]), arrays))
        self.offsets = np.cumsum([0] + [e.n for e in self.episodes])

    def _skip(self, bag: Path, reason: str) -> None:
        log.warning("skipping bag %s: %s", bag, reason)
        self.skipped.append((str(bag), reason))

    def _cached(self, bag: Path) -> tuple[dict[str, np.ndarray], dict]:
        files = sorted(p for p in bag.iterdir() if p.suffix in (".mcap", ".db3"))
        if not files:
            raise BagError("no .mcap or .db3 file in the bag folder")
        key = {"v": CACHE_VERSION, "files": [[p.name, p.stat().st_size, p.stat().st_mtime_ns] for p in files]}
        cache = self._caches.get(bag.parent, self.cache)
        try:
            cache.mkdir(parents=True, exist_ok=True)
        except OSError:
            pass  # reported below, where the cache is written
        # Several processes (test workers, training workers, a benchmark beside a training run)
        # may open the same bag for the first time at once; without the lock they decode into
        # one temporary folder and one of them reads a half-written cache.
        try:
            lock = open(cache / f".{bag.name}.lock", "w")
        except OSError:  # a read-only cache someone else built: nothing will be written
            return self._cached_locked(bag, cache / bag.name, key)
        with lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            return self._cached_locked(bag, cache / bag.name, key)

    def _cached_locked(self, bag: Path, cdir: Path, key: dict) -> tuple[dict[str, np.ndarray], dict]:
        cache = cdir.parent
        kfile = cdir / "key.json"
        if kfile.exists() and json.loads(kfile.read_text()) == key:
            meta = json.loads((cdir / "meta.json").read_text())
            arrays = {p.stem: _load(p) for p in cdir.glob("*.npy")}
            if not all(k in arrays for k in POSE_FIELDS):  # a cache from before poses were kept
                for k, v in decode_poses(bag, np.asarray(arrays["stamp_ns"])).items():
                    tmp = cdir / f"{k}.{os.getpid()}.tmp"
                    with open(tmp, "wb") as f:
                        np.save(f, v)
                    tmp.rename(cdir / f"{k}.npy")
                    arrays[k] = _load(cdir / f"{k}.npy")
            return arrays, meta
        arrays, meta = decode_bag(bag)
        tmp = cache / f".{bag.name}.tmp"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        for k, v in arrays.items():
            np.save(tmp / f"{k}.npy", v)
        (tmp / "meta.json").write_text(json.dumps(meta))
        (tmp / "key.json").write_text(json.dumps(key))
        shutil.rmtree(cdir, ignore_errors=True)
        tmp.rename(cdir)
        return {p.stem: _load(p) for p in cdir.glob("*.npy")}, meta

    def __len__(self) -> int:
        return int(self.offsets[-1])

    def locate(self, i: int) -> tuple[_Episode, int]:
        if not 0 <= i < len(self):
            raise IndexError(i)
        e = int(np.searchsorted(self.offsets, i, side="right") - 1)
        return self.episodes[e], int(i - self.offsets[e])

    def __getitem__(self, i: int) -> dict:
        ep, k = self.locate(i)
        a = ep.arrays
        item = {
            "rgb": torch.from_numpy(np.ascontiguousarray(a["rgb"][k].transpose(2, 0, 1))),
            "semantic": torch.from_numpy(a["semantic"][k].astype(np.int64)),
            "depth": torch.from_numpy(a["depth"][k].astype(np.float32)),
            "instruction": ep.meta.get("instruction_text", ""),
            "episode": ep.name,
            "frame": k,
        }
        for f in LABEL_FIELDS:
            v = a[f][k]
            item[f] = torch.tensor(float(v) if f not in ("stamp_ns",) else int(v))
        return item
