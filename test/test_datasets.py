"""Datasets as bags: record through the real nodes and read back, resume after a kill,
skip a corrupt bag."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
import pytest

from sdv_bench.data.collect import CollectionWorker, plan_episodes
from sdv_data.bag_io import EPISODE_FILE, PARTIAL_DIR, PER_FRAME_TOPICS, TYPESTORE, compress_image, decompress_image, stored_topic
from sdv_data.dataset import BagDataset
from sdv_sim.commands import LowLevelCommand as C


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """Two short episodes recorded through town_sim + expert + recorder in lockstep."""
    out = tmp_path_factory.mktemp("bags")
    plans = plan_episodes(["dense"], [0, 1], 2, seed=7, npc_range=(2, 4), noise_fraction=0.5)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    from conftest import reserved_domain

    w = CollectionWorker(str(out), domain_id=reserved_domain(0), width=80, height=40)
    try:
        results = [w.run(p) for p in plans]
    finally:
        w.close()
    return out, results


def test_recorded_episode_reads_back(recorded):
    from rosbags.highlevel import AnyReader

    out, results = recorded
    assert all(r["status"] == "ok" for r in results), results
    for r in results:
        bag = Path(r["path"])
        meta = json.loads((bag / EPISODE_FILE).read_text())
        assert meta["frames"] == r["frames"] >= 50
        assert meta["outcome"]["driven_lanes"] == meta["route"]["lanes"]  # the instructed route was driven
        with AnyReader([bag]) as reader:
            counts = Counter(c.topic for c in reader.connections for _ in range(c.msgcount))
            assert {c.msgtype for c in reader.connections if "compressed" in c.topic} == {"sensor_msgs/msg/CompressedImage"}
        for t in PER_FRAME_TOPICS:
            assert counts[stored_topic(t, True)] == meta["frames"], t
        assert counts["/instruction/text"] == 1  # absolute names, as rosbag2 writes them
        assert all(t.startswith("/") for t in counts)
        assert set(meta["message_counts"]) == {t.lstrip("/") for t in counts}
    ds = BagDataset(out)
    assert not ds.skipped and len(ds) == sum(r["frames"] for r in results)
    for ep in ds.episodes:
        stamps = np.asarray(ep.arrays["stamp_ns"])
        assert np.all(np.diff(stamps) == 100_000_000)  # every frame, 0.1 s apart, once
        names = [C(int(c)).name for c in ep.arrays["command"]]
        assert names == ep.meta["low_level_commands"]  # the labels the expert published
        assert ep.meta["instruction_text"] == ep.meta["instruction"]["text"]
    item = ds[5]
    assert item["rgb"].shape == (3, 40, 80) and item["semantic"].shape == (40, 80)
    assert item["semantic"].max() < 10 and np.isfinite(item["steer"].item())
    noisy = [e for e in ds.episodes if e.meta["noise"]]
    if noisy:  # the executed (noisy) steer differs from the clean label somewhere
        a = noisy[0].arrays
        assert np.abs(np.asarray(a["exec_steer"]) - np.asarray(a["steer"])).max() > 0.01


def test_a_recorded_bag_decodes_whole_in_the_mcap_ros2_reader_foxglove_uses(recorded):
    """Every message of a recorded bag, read with the `mcap` package's ROS 2 decoder (the
    reader Foxglove and `ros2 bag` use, not rosbags that wrote it): absolute topic names,
    ROS 2 schemas, and as many messages per topic as episode.json counts."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out, results = recorded
    bag = Path(results[0]["path"])
    meta = json.loads((bag / EPISODE_FILE).read_text())
    counts: Counter = Counter()
    with open(next(bag.glob("*.mcap")), "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            counts[channel.topic] += 1
            assert channel.message_encoding == "cdr" and schema.encoding == "ros2msg"
            if channel.topic == "/vehicle/odometry":
                assert decoded.header.stamp.sec * 1_000_000_000 + decoded.header.stamp.nanosec == message.log_time
            if channel.topic == "/camera/rgb/image_raw/compressed":  # image_transport's names
                assert decoded.format.startswith("rgb8") and len(decoded.data) > 100
            if channel.topic == "/camera/depth/image_raw/compressedDepth":
                # compressed_depth_image_transport's layout: a 12-byte ConfigHeader, then a
                # 16-bit PNG of millimetres (0: nothing measured), decoded here as it decodes it
                assert decoded.format == "16UC1; compressedDepth png"
                mm = cv2.imdecode(np.frombuffer(bytes(decoded.data[12:]), np.uint8), cv2.IMREAD_UNCHANGED)
                assert mm.dtype == np.uint16 and mm.shape == (40, 80) and 0 < mm.max() <= 65500
    assert all(t.startswith("/") for t in counts)
    assert {t.lstrip("/"): n for t, n in counts.items()} == meta["message_counts"]


def test_bag_metadata_is_what_ros2_bag_record_writes(recorded):
    """metadata.yaml as rosbag2 writes it: every topic with the QoS its publisher offered (a
    replay re-offers the latched town, instruction and static transforms as latched), the
    distribution's name, and the graph's TF and clock recorded with the typed control."""
    import yaml
    from rosbags.highlevel import AnyReader

    _, results = recorded
    bag = Path(results[0]["path"])
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["ros_distro"] == "jazzy"
    topics = {t["topic_metadata"]["name"]: t["topic_metadata"] for t in info["topics_with_message_count"]}
    assert {"/tf", "/tf_static", "/clock", "/vehicle/control"} <= topics.keys()
    assert topics["/vehicle/control"]["type"] == "sdv_interfaces/msg/VehicleControl"
    for name, meta in topics.items():
        qos = meta["offered_qos_profiles"]
        assert len(qos) == 1, name
        latched = name in ("/sim/town", "/instruction/text", "/tf_static")
        assert qos[0]["durability"] == ("transient_local" if latched else "volatile"), name
        assert qos[0]["reliability"] == "reliable", name  # the collector records its sensors reliable
        assert qos[0]["history"] == "keep_last" and qos[0]["depth"] >= 1, name
    with AnyReader([bag]) as reader:
        frames = {}
        for conn, _, raw in reader.messages([c for c in reader.connections if c.topic in ("/tf", "/tf_static")]):
            for t in reader.deserialize(raw, conn.msgtype).transforms:
                frames[t.child_frame_id] = t.header.frame_id
    assert frames == {"odom": "map", "base_link": "odom", "camera_link": "base_link", "camera_optical": "camera_link"}


def test_bags_recorded_before_image_transport_names_still_read(tmp_path):
    """An image under the old stored name and sdv's old depth format reads as before."""
    from sdv_data.bag_io import LEGACY_DEPTH_FORMAT, image_of

    assert image_of("/camera/rgb/compressed") == "rgb" and image_of("/camera/depth/image_raw/compressedDepth") == "depth"
    mm = np.array([[1500, 65535]], np.uint16)
    ok, buf = cv2.imencode(".png", mm)
    from types import SimpleNamespace

    d = decompress_image(SimpleNamespace(format=LEGACY_DEPTH_FORMAT, data=np.frombuffer(buf.tobytes(), np.uint8)))
    assert d[0, 0] == np.float32(1.5) and np.isinf(d[0, 1])


def test_image_compression_is_lossless(recorded):
    from rclpy.serialization import serialize_message

    from sdv_sim import ros_io

    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (20, 30, 3), dtype=np.uint8)
    sem = rng.integers(0, 10, (20, 30), dtype=np.uint8)
    depth = rng.uniform(0.5, 60.0, (20, 30)).astype(np.float32)
    depth[0, 0] = 150.0
    st = ros_io.stamp_of(1.5)
    for arr, enc in ((rgb, "rgb8"), (sem, "mono8"), (depth, "32FC1")):
        raw = serialize_message(ros_io.image_msg(arr, enc, st))
        msg = TYPESTORE.deserialize_cdr(compress_image(raw), "sensor_msgs/msg/CompressedImage")
        back = decompress_image(msg)
        if enc == "32FC1":
            assert np.isinf(back[0, 0]) and np.abs(back[1:] - depth[1:]).max() <= 0.0006
        else:
            assert np.array_equal(back, arr)
        assert msg.header.stamp.sec == 1 and msg.header.stamp.nanosec == 500_000_000


def test_corrupt_bag_is_reported_and_skipped(recorded, tmp_path):
    out, results = recorded
    root = tmp_path / "mixed"
    root.mkdir()
    good, bad = Path(results[0]["path"]), Path(results[1]["path"])
    shutil.copytree(good, root / good.name)
    shutil.copytree(bad, root / "truncated")
    mcap = next((root / "truncated").glob("*.mcap"))
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) // 3])
    (root / "nometa").mkdir()
    ds = BagDataset(root)
    names = {Path(p).name: why for p, why in ds.skipped}
    assert set(names) == {"truncated", "nometa"}
    assert "episode.json" in names["nometa"] and names["truncated"]
    assert len(ds) == results[0]["frames"]


def test_killed_collection_resumes(tmp_path):
    from conftest import reserved_domain

    exe = os.path.join(os.path.dirname(sys.executable), "sdv-collect")
    if not os.path.exists(exe):
        pytest.skip("package not pip-installed in this environment")
    out = tmp_path / "c"
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    args = [
        exe,
        "--out",
        str(out),
        "--families",
        "dense",
        "--town-seeds",
        "0",
        "--episodes-per-family",
        "3",
        "--width",
        "64",
        "--height",
        "32",
        "--npcs",
        "0",
        "--domain-base",
        str(reserved_domain(5)),
        "--noise-fraction",
        "0",
        "--two-step-fraction",
        "0",
    ]
    p = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, start_new_session=True)
    first = None
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline:
            done = [d for d in out.glob("dense-*") if (d / EPISODE_FILE).exists()] if out.exists() else []
            partial = list((out / PARTIAL_DIR).glob("*")) if (out / PARTIAL_DIR).exists() else []
            if done and partial and any(q.name not in {d.name for d in done} for q in partial):
                first = done[0]
                break
            time.sleep(0.05)
        assert first is not None, "collection never got to a second episode"
    finally:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()
    assert list((out / PARTIAL_DIR).iterdir())  # the killed episode's half bag is there ...
    mtime = (first / EPISODE_FILE).stat().st_mtime_ns
    r = subprocess.run(args, capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "already done" in r.stdout
    bags = sorted(d.name for d in out.glob("dense-*") if (d / EPISODE_FILE).exists())
    assert len(bags) == 3
    assert (first / EPISODE_FILE).stat().st_mtime_ns == mtime  # ... complete ones are kept, not redone
    assert not (out / PARTIAL_DIR).exists() or not list((out / PARTIAL_DIR).iterdir())


def test_committed_sample_bags(tmp_path):
    root = Path(__file__).resolve().parent.parent / "bags" / "sample"
    from sdv_bench.data.stats import check_bag

    bags = sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))
    assert len(bags) >= 2
    for b in bags:
        assert check_bag(b) == []
    ds = BagDataset(root, cache_dir=tmp_path / "cache")
    frames = sum(json.loads((b / EPISODE_FILE).read_text())["frames"] for b in bags)
    assert len(ds) == frames and not ds.skipped
    assert len(BagDataset(root, split="train", cache_dir=tmp_path / "cache")) == frames  # town seed 0
    assert len(BagDataset(root, split="test", cache_dir=tmp_path / "cache")) == 0
    assert {e.meta["town"]["family"] for e in ds.episodes} == {"dense", "sparse"}


def test_dataset_over_several_collection_folders(tmp_path):
    """A later collection is added beside the first: both read as one dataset, each
    folder keeping its own cache."""
    import shutil

    root = Path(__file__).resolve().parent.parent / "bags" / "sample"
    a, b = tmp_path / "a", tmp_path / "b"
    bags = sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))
    for dst, bag in ((a, bags[0]), (b, bags[1])):
        dst.mkdir()
        shutil.copytree(bag, dst / bag.name)
    ds = BagDataset([a, b])
    assert [e.name for e in ds.episodes] == [bags[0].name, bags[1].name] and not ds.skipped
    assert (a / ".cache" / bags[0].name).is_dir() and (b / ".cache" / bags[1].name).is_dir()
    assert len(ds) == len(BagDataset(a)) + len(BagDataset(b))
    with pytest.raises(FileNotFoundError, match="does not exist"):
        BagDataset([a, tmp_path / "missing"])


def test_collection_aimed_at_instruction_kinds(tmp_path):
    """--kinds: each episode asks for a kind in turn; the seed that gave it is recorded."""
    from conftest import reserved_domain

    from sdv_bench.data.collect import plan_episodes

    plans = plan_episodes(["dense"], [0, 1], 4, 3, kinds=["ordinal", "two_step"])
    assert [p.kind for p in plans] == ["ordinal", "two_step"] * 2 and [p.decisions for p in plans] == [1, 2] * 2
    assert plan_episodes(["dense"], [0], 2, 3) == plan_episodes(["dense"], [0], 2, 3)
    assert all(p.kind is None for p in plan_episodes(["dense"], [0], 2, 3))
    exe = os.path.join(os.path.dirname(sys.executable), "sdv-collect")
    if not os.path.exists(exe):
        pytest.skip("package not pip-installed in this environment")
    out = tmp_path / "k"
    r = subprocess.run(
        [
            exe,
            "--out",
            str(out),
            "--families",
            "dense",
            "--town-seeds",
            "0",
            "--episodes-per-family",
            "1",
            "--width",
            "64",
            "--height",
            "32",
            "--npcs",
            "0",
            "--kinds",
            "skip",
            "--noise-fraction",
            "0",
            "--domain-base",
            str(reserved_domain(13)),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        env=dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST"),
    )
    assert r.returncode == 0, r.stdout + r.stderr
    meta = json.loads(next(out.glob("dense-*/episode.json")).read_text())
    assert meta["instruction"]["kind"] == "skip" and meta["plan"]["kind"] == "skip"
    assert meta["plan"]["episode_seed_used"] >= meta["plan"]["episode_seed"]
    assert meta["route"]["skipped"] >= 1 and meta["outcome"]["clean"]
    from sdv_data.bag_io import verify_checksums  # recorded bags are sealed

    assert meta["sealed"] and verify_checksums(next(out.glob("dense-*")))


def test_a_collection_episode_whose_sim_stops_stepping_is_given_up_not_waited_on(tmp_path, monkeypatch):
    """A worker once waited forever on an episode whose frames stopped advancing; now the
    episode is reported as an error naming what the graph waited for, and no bag is left."""
    from conftest import reserved_domain
    from rclpy.parameter import Parameter

    from sdv_bench.data import collect

    monkeypatch.setattr(collect, "STALL_S", 2.0)
    plan = plan_episodes(["dense"], [0], 1, seed=7, npc_range=(0, 0), noise_fraction=0.0)[0]
    w = CollectionWorker(str(tmp_path), domain_id=reserved_domain(2), width=64, height=32)
    try:
        w.expert.set_parameters([Parameter("drive", value=False)])  # nobody answers the lockstep
        r = w.run(plan)
    finally:
        w.close()
    assert r["status"] == "error" and r["why"].startswith("stalled: frame 0 did not advance"), r
    assert not [p for p in tmp_path.iterdir() if not p.name.startswith(".")]


def test_a_bag_opened_by_several_processes_at_once_is_cached_once_and_whole(tmp_path):
    """xdist workers, training workers and a benchmark beside a training run all open the
    committed sample bags; before the per-bag lock two first users decoded into one
    temporary folder and one read a half-written cache (CI: `KeyError: 'rgb'`)."""
    root = Path(__file__).resolve().parent.parent / "bags" / "sample"
    bags = sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))
    for bag in bags:
        shutil.copytree(bag, tmp_path / "d" / bag.name)
    go = tmp_path / "go"
    code = (
        "import sys, json, os, time; from pathlib import Path; from sdv_data.dataset import BagDataset\n"
        "Path(sys.argv[2] + '.' + sys.argv[3]).touch()\n"
        "while not os.path.exists(sys.argv[2]): time.sleep(0.002)\n"  # all three start at once, imports done
        "ds = BagDataset(sys.argv[1])\n"
        "print(json.dumps([len(ds), sorted(set.intersection(*(set(e.arrays) for e in ds.episodes))), len(ds.skipped)]))"
    )
    procs = [
        subprocess.Popen([sys.executable, "-c", code, str(tmp_path / "d"), str(go), str(i)], stdout=subprocess.PIPE, text=True)
        for i in range(4)
    ]
    deadline = time.monotonic() + 120
    while len(list(tmp_path.glob("go.*"))) < 4 and time.monotonic() < deadline:
        time.sleep(0.01)
    go.touch()
    results = [json.loads(p.communicate(timeout=300)[0]) for p in procs]
    assert all(p.returncode == 0 for p in procs)
    frames = sum(json.loads((b / EPISODE_FILE).read_text())["frames"] for b in bags)
    for n, keys, skipped in results:
        assert n == frames and skipped == 0 and {"rgb", "semantic", "depth", "speed", "x"} <= set(keys)
    assert all(r == results[0] for r in results)


def test_a_collection_worker_that_dies_is_replaced_and_its_episode_redone_on_resume(tmp_path, monkeypatch):
    """A worker killed as it starts an episode (SDV_COLLECT_KILL_ONCE) neither hangs the
    collection nor loses the episodes after it: a new worker takes its place, the lost one is
    reported as an error and collected by the next run."""
    from conftest import reserved_domain

    from sdv_bench.data.collect import main

    args = ["--out", str(tmp_path / "c"), "--families", "dense", "--town-seeds", "0", "--episodes-per-family", "3"]
    args += ["--width", "64", "--height", "32", "--npcs", "0", "--noise-fraction", "0", "--two-step-fraction", "0"]
    args += ["--workers", "1", "--domain-base", str(reserved_domain(6))]
    plans = plan_episodes(["dense"], [0], 3, seed=0, npc_range=(0, 0), noise_fraction=0.0, two_step_fraction=0.0)
    monkeypatch.setenv("SDV_COLLECT_KILL_ONCE", f"{plans[1].name}:{tmp_path / 'killed'}")
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    assert main(args) == 0
    assert (tmp_path / "killed").exists()
    bags = {d.name for d in (tmp_path / "c").glob("dense-*") if (d / EPISODE_FILE).exists()}
    assert bags == {plans[0].name, plans[2].name}
    assert main(args) == 0
    bags = {d.name for d in (tmp_path / "c").glob("dense-*") if (d / EPISODE_FILE).exists()}
    assert bags == {p.name for p in plans}
