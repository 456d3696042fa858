"""Perception: the UNet learns, checkpoints guard their class table, evaluation uses
real predictions on the committed sample bags, and the segmenter node answers over rclpy."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from torch.nn import functional as F

from sdv_perception.checkpoint import CheckpointError, load, save
from sdv_perception.classes import CLASS_NAMES, NUM_CLASSES, merge
from sdv_perception.metrics import confusion, iou
from sdv_perception.unet import UNet

ROOT = Path(__file__).resolve().parent.parent
SAMPLE = ROOT / "bags" / "sample"
SHIPPED = ROOT / "sdv_perception" / "checkpoints" / "segmenter.pt"


@pytest.fixture(scope="module")
def frames():
    from sdv_sim import CameraConfig, EpisodeConfig, SimConfig, TownEnv

    env = TownEnv(SimConfig(camera=CameraConfig(width=64, height=32)))
    obs, _ = env.reset(options=EpisodeConfig("dense", 0, 2, npc_count=3))
    out = []
    for _k in range(4):
        for _ in range(8):
            obs, *_ = env.step(0.0, 0.4, 0.0)
        out.append((obs.rgb.copy(), merge(obs.semantic)))
    env.close()
    rgb = torch.from_numpy(np.stack([f[0] for f in out])).permute(0, 3, 1, 2).float() / 255
    sem = torch.from_numpy(np.stack([f[1] for f in out]).astype(np.int64))
    return rgb, sem


def test_unet_overfits_a_handful_of_frames(frames):
    torch.manual_seed(0)
    rgb, sem = frames
    m = UNet(NUM_CLASSES, base=8)
    opt = torch.optim.Adam(m.parameters(), lr=1e-2)
    losses = []
    for _ in range(120):
        loss = F.cross_entropy(m(rgb), sem)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < losses[0] / 10
    m.eval()
    with torch.no_grad():
        acc = (m(rgb).argmax(1) == sem).float().mean().item()
    assert acc > 0.9


def test_checkpoint_round_trip_and_refusals(tmp_path, frames):
    rgb, _ = frames
    m = UNet(NUM_CLASSES, base=8).eval()
    p = tmp_path / "seg.pt"
    save(str(p), m, {"note": "x"})
    m2, extra = load(str(p))
    assert extra["note"] == "x"
    with torch.no_grad():
        assert torch.allclose(m(rgb), m2(rgb))
    other = tuple(CLASS_NAMES[:-1]) + ("pedestrian",)
    save(str(tmp_path / "other.pt"), m, class_names=other)
    with pytest.raises(CheckpointError) as e:
        load(str(tmp_path / "other.pt"))
    assert "pedestrian" in str(e.value) and "traffic_control" in str(e.value)  # both tables named
    ck = torch.load(p, weights_only=False)
    ck["config"]["base"] = 16
    torch.save(ck, tmp_path / "shape.pt")
    with pytest.raises(CheckpointError, match="do not fit"):
        load(str(tmp_path / "shape.pt"))
    (tmp_path / "junk.pt").write_bytes(b"\x00" * 10)
    with pytest.raises(CheckpointError, match="cannot read"):
        load(str(tmp_path / "junk.pt"))


def test_lovasz_loss_is_zero_when_perfect_and_tracks_iou():
    from sdv_perception.losses import lovasz_softmax, segmentation_loss

    target = torch.zeros(1, 8, 8, dtype=torch.int64)
    target[:, 2:4, 2:4] = 1
    perfect = F.one_hot(target, 2).permute(0, 3, 1, 2).float() * 50.0
    assert lovasz_softmax(perfect, target).item() < 1e-6
    # Confident and fat: class 1 painted over a 4x4 block around its 2x2 truth (IoU 4/16).
    fat = torch.zeros(1, 8, 8, dtype=torch.int64)
    fat[:, 1:5, 1:5] = 1
    fat_logits = F.one_hot(fat, 2).permute(0, 3, 1, 2).float() * 50.0
    loss = lovasz_softmax(fat_logits, target).item()
    # With hard predictions the Lovász extension equals the Jaccard loss: mean over classes of 1 - IoU.
    iou_bg, iou_fg = 48 / 60, 4 / 16
    assert loss == pytest.approx(((1 - iou_bg) + (1 - iou_fg)) / 2, abs=1e-4)
    logits = torch.randn(2, NUM_CLASSES, 6, 10, requires_grad=True)
    y = torch.randint(0, NUM_CLASSES, (2, 6, 10))
    segmentation_loss(logits, y, "ce+lovasz").backward()
    assert torch.isfinite(logits.grad).all() and logits.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="ce, lovasz or ce\\+lovasz"):
        segmentation_loss(logits, y, "dice")


def test_calibration_moves_an_over_predicted_class_back():
    from sdv_perception.calibration import calibrate_bias

    torch.manual_seed(0)
    target = torch.zeros(4, 16, 16, dtype=torch.int64)
    target[:, 6:10, 6:10] = 1
    logits = torch.zeros(4, 2, 16, 16)
    logits[:, 1, 4:12, 4:12] = 1.0  # class 1 wins on a block four times its true area...
    logits[:, 1, 6:10, 6:10] = 3.0  # ...but is most confident where it is right
    before = iou(confusion(logits.argmax(1), target, 2))
    bias = calibrate_bias(logits, target, 2)
    after = iou(confusion((logits + bias.view(1, -1, 1, 1)).argmax(1), target, 2))
    assert before[1] == pytest.approx(0.25)
    assert -3.0 <= bias[1].item() < -1.0 and after[1] == pytest.approx(1.0)


def test_inference_form_matches_the_trained_model(frames, tmp_path):
    rgb, _ = frames
    torch.manual_seed(1)
    m = UNet(NUM_CLASSES, base=8)
    m.train()
    with torch.no_grad():  # give BatchNorm non-trivial running statistics
        for _ in range(3):
            m(rgb)
    m.eval()
    m.logit_bias.copy_(torch.linspace(-1, 1, NUM_CLASSES))
    p = tmp_path / "seg.pt"
    save(str(p), m)
    fused, _ = load(str(p), inference=True)
    assert not any(isinstance(x, torch.nn.BatchNorm2d) for x in fused.modules())
    with torch.no_grad():
        assert torch.allclose(m(rgb), fused(rgb), atol=1e-4)
    # A checkpoint saved before logit offsets existed still loads, with zero offsets.
    ck = torch.load(p, weights_only=False)
    del ck["state_dict"]["logit_bias"]
    torch.save(ck, tmp_path / "old.pt")
    old, _ = load(str(tmp_path / "old.pt"))
    assert torch.equal(old.logit_bias, torch.zeros(NUM_CLASSES))


@pytest.mark.skipif(not SHIPPED.exists(), reason="no shipped segmenter checkpoint yet")
def test_evaluation_on_sample_bags_uses_real_predictions(tmp_path):
    from sdv_data.dataset import BagDataset
    from sdv_perception.train import batch_of, evaluate

    model, extra = load(str(SHIPPED))
    ds = BagDataset(SAMPLE, cache_dir=tmp_path / "cache")
    assert len(ds) > 100 and not ds.skipped
    idx = np.arange(0, len(ds), 25)
    conf = evaluate(model, ds, idx)
    rgb, sem = batch_of(ds, idx)
    with torch.no_grad():
        pred = model(rgb).argmax(1)
    assert np.array_equal(conf, confusion(pred, sem, NUM_CLASSES))
    assert conf.sum() == len(idx) * 88 * 200
    miou = np.nanmean(iou(conf))
    assert 0.5 < miou <= 1.0  # a trained model, not chance (chance is about 0.1)


def test_segmenter_node_answers_with_same_stamp(ros_context, tmp_path):
    from conftest import spin_until
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image

    from sdv_perception.segmenter_node import SegmenterNode
    from sdv_sim import ros_io

    ctx, _ = ros_context
    ck = tmp_path / "seg.pt"
    save(str(ck), UNet(NUM_CLASSES, base=8).eval())
    node = SegmenterNode(
        context=ctx, parameter_overrides=[Parameter("checkpoint", value=str(ck)), Parameter("publish_color", value=True)]
    )
    cam = Node("camera", context=ctx)
    pub = cam.create_publisher(Image, "camera/rgb/image_raw", QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT))
    got = []
    cam.create_subscription(
        Image, "perception/segmentation", got.append, QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    )
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    ex.add_node(cam)
    try:
        spin_until(ex, lambda: pub.get_subscription_count() > 0, timeout=5)
        rng = np.random.default_rng(0)
        img = rng.integers(0, 255, (88, 200, 3), dtype=np.uint8)
        pub.publish(ros_io.image_msg(img, "rgb8", ros_io.stamp_of(3.2)))
        assert spin_until(ex, lambda: len(got) >= 1, timeout=10)
        out = got[-1]
        assert (out.header.stamp.sec, out.header.stamp.nanosec) == (3, 200_000_000)
        assert out.encoding == "mono8" and (out.height, out.width) == (88, 200)
        assert ros_io.image_array(out).max() < NUM_CLASSES
        # Another size is resized; another encoding is rejected; the node keeps serving.
        pub.publish(ros_io.image_msg(rng.integers(0, 255, (176, 400, 3), dtype=np.uint8), "rgb8", ros_io.stamp_of(3.3)))
        assert spin_until(ex, lambda: len(got) >= 2, timeout=10)
        assert (got[-1].height, got[-1].width) == (88, 200)
        pub.publish(ros_io.image_msg(np.zeros((88, 200), np.uint8), "mono8", ros_io.stamp_of(3.4)))
        spin_until(ex, lambda: node.rejected >= 1, timeout=5)
        assert node.rejected == 1
        pub.publish(ros_io.image_msg(img, "rgb8", ros_io.stamp_of(3.8)))  # 3 frames never arrived
        assert spin_until(ex, lambda: len(got) >= 3, timeout=10)
        assert node.dropped == 4  # 3.5, 3.6, 3.7 and the rejected 3.4 were never segmented
        from sdv_base.ros_graph import EPISODE_CLOCK_GAP_S

        pub.publish(ros_io.image_msg(img, "rgb8", ros_io.stamp_of(3.8 + EPISODE_CLOCK_GAP_S)))  # town_sim's next episode
        assert spin_until(ex, lambda: len(got) >= 4, timeout=10)
        assert node.dropped == 4  # a new episode's clock leap is no frame lost
    finally:
        ex.shutdown()
        node.destroy_node()
        cam.destroy_node()


def test_training_cli_checkpoints_resumes_fine_tunes_and_calibrates(tmp_path, capsys):
    """The CLI end to end on the committed sample bags: a short run, a resume that has
    nothing left to do, a fine-tune from a checkpoint, and the refusals."""
    import shutil

    from sdv_perception.train import main as train_main

    data = tmp_path / "bags"
    shutil.copytree(SAMPLE, data)  # the dataset writes its cache next to the bags
    out = tmp_path / "run"
    args = [
        "--data",
        str(data),
        "--out",
        str(out),
        "--epochs",
        "1",
        "--batch",
        "8",
        "--stride",
        "20",
        "--threads",
        "1",
        "--base",
        "4",
    ]
    assert train_main(args) == 0
    printed = capsys.readouterr().out
    assert "epoch 1: val mIoU" in printed and "calibrated" in printed
    model, extra = load(str(out / "best.pt"))
    assert model.config["base"] == 4
    assert extra["training"]["loss"] == "ce+lovasz" and len(extra["history"]) == 1
    assert set(extra["calibration"]["logit_bias"]) == set(CLASS_NAMES)
    assert torch.equal(model.logit_bias, torch.tensor([extra["calibration"]["logit_bias"][n] for n in CLASS_NAMES]))
    # Resume with every epoch done: no training, same history.
    assert train_main(args + ["--resume", "--no-calibrate"]) == 0
    assert "resumed from" in capsys.readouterr().out
    _, extra2 = load(str(out / "last.pt"))
    assert len(extra2["history"]) == 1
    # Fine-tune from it: the base comes from the checkpoint, offsets restart at zero before training.
    out2 = tmp_path / "ft"
    assert (
        train_main(
            [
                "--data",
                str(data),
                "--out",
                str(out2),
                "--epochs",
                "1",
                "--batch",
                "8",
                "--stride",
                "20",
                "--threads",
                "1",
                "--init",
                str(out / "best.pt"),
                "--loss",
                "ce",
                "--no-calibrate",
            ]
        )
        == 0
    )
    ft, extra3 = load(str(out2 / "best.pt"))
    assert ft.config["base"] == 4 and extra3["training"]["init"] == str(out / "best.pt")
    assert torch.equal(ft.logit_bias, torch.zeros(NUM_CLASSES))
    capsys.readouterr()
    (tmp_path / "junk.pt").write_bytes(b"junk")
    assert train_main(["--data", str(data), "--out", str(tmp_path / "x"), "--init", str(tmp_path / "junk.pt")]) == 2
    assert "cannot read segmenter checkpoint" in capsys.readouterr().out
    assert train_main(["--data", str(tmp_path / "nothing"), "--out", str(tmp_path / "y")]) == 2
