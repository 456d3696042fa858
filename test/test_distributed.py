"""Data-parallel policy training (issue 16): sdv-train-policy under torchrun with 2 gloo
processes trains, writes its checkpoints from rank 0 only, and resumes; the batch must
split evenly over the processes."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np

from sdv_control.policy.network import checkpoint as ckpt

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SAMPLE = os.path.join(ROOT, "bags", "sample")
TORCHRUN = os.path.join(os.path.dirname(sys.executable), "torchrun")


def _run(out, *extra, nproc=2):
    cmd = [
        TORCHRUN,
        "--standalone",
        "--nproc_per_node",
        str(nproc),
        "-m",
        "sdv_control.policy.training.policy",
        "--data",
        SAMPLE,
        "--val-data",
        SAMPLE,
        "--seen-val-data",
        "",
        "--out",
        str(out),
        "--batch",
        "8",
        "--samples",
        "64",
        "--eval-every",
        "32",
        "--threads",
        "1",
        "--preset",
        "resnet10s",
        *extra,
    ]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return subprocess.run(cmd, capture_output=True, text=True, timeout=240, env=env, cwd=ROOT)


def test_two_process_ddp_trains_checkpoints_once_and_resumes(tmp_path):
    out = tmp_path / "ddp"
    r = _run(out)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    # rank 0 alone prints the run's figures
    assert r.stdout.count('"best_score"') == 1 and '"processes": 2' in r.stdout
    st = ckpt.read(str(out / "last.pt"))
    assert st["extra"]["training"]["processes"] == 2 and st["extra"]["training"]["backend"] == "gloo"
    assert [h["samples"] for h in st["extra"]["history"]] == [32, 64]  # global samples, as one process
    assert all(np.isfinite(h["score"]) for h in st["extra"]["history"])
    assert not any(k.startswith("module.") for k in st["state_dict"])  # loadable without DDP
    ckpt.load(str(out / "best.pt"), agent="modelv2")
    assert sorted(os.listdir(out)) == ["best.pt", "last.pt"]
    r = _run(out, "--resume")
    assert r.returncode == 0 and "resumed from" in r.stdout


def test_batch_must_split_over_the_processes(tmp_path):
    r = _run(tmp_path / "odd", "--batch", "7")
    assert r.returncode != 0 and "not divisible by the 2 processes" in r.stdout


def test_segmenter_trains_data_parallel_like_one_process(tmp_path):
    """sdv-train-segmenter under torchrun: one summary from rank 0, global sample counts
    equal to a single process's, a checkpoint that loads without DDP."""
    from sdv_perception.checkpoint import load

    common = [
        "--data",
        SAMPLE,
        "--epochs",
        "1",
        "--batch",
        "8",
        "--stride",
        "12",
        "--base",
        "8",
        "--no-calibrate",
        "--threads",
        "1",
    ]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    two = subprocess.run(
        [
            TORCHRUN,
            "--standalone",
            "--nproc_per_node",
            "2",
            "-m",
            "sdv_perception.train",
            *common,
            "--out",
            str(tmp_path / "two"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
        cwd=ROOT,
    )
    assert two.returncode == 0, two.stdout[-2000:] + two.stderr[-2000:]
    assert two.stdout.count('"best_val_miou"') == 1 and '"processes": 2' in two.stdout
    one = subprocess.run(
        [sys.executable, "-m", "sdv_perception.train", *common, "--out", str(tmp_path / "one")],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
        cwd=ROOT,
    )
    assert one.returncode == 0, one.stdout[-2000:] + one.stderr[-2000:]
    _, ex2 = load(str(tmp_path / "two" / "last.pt"))
    _, ex1 = load(str(tmp_path / "one" / "last.pt"))
    assert ex2["history"][-1]["samples"] == ex1["history"][-1]["samples"] > 0
    assert ex2["training"]["processes"] == 2 and np.isfinite(ex2["history"][-1]["val_miou"])
