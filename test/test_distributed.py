"""Data-parallel policy training (issue 16): sdv-train-policy under torchrun with 2 gloo
processes trains, writes its checkpoints from rank 0 only, and resumes; the batch must
split evenly over the processes."""
from __future__ import annotations

import os
import subprocess
import sys

import numpy as np

from sdv_control.policy import checkpoint as ckpt

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SAMPLE = os.path.join(ROOT, "bags", "sample")
TORCHRUN = os.path.join(os.path.dirname(sys.executable), "torchrun")


def _run(out, *extra, nproc=2):
    cmd = [TORCHRUN, "--standalone", "--nproc_per_node", str(nproc), "-m", "sdv_control.policy.train",
           "--data", SAMPLE, "--val-data", SAMPLE, "--seen-val-data", "", "--out", str(out), "--batch", "8",
           "--samples", "64", "--eval-every", "32", "--threads", "1", "--preset", "resnet10s", *extra]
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
    assert [h["samples"] for h in st["extra"]["history"]] == [32, 64]       # global samples, as one process
    assert all(np.isfinite(h["score"]) for h in st["extra"]["history"])
    assert not any(k.startswith("module.") for k in st["state_dict"])   # loadable without DDP
    ckpt.load(str(out / "best.pt"), agent="modelv2")
    assert sorted(os.listdir(out)) == ["best.pt", "last.pt"]
    r = _run(out, "--resume")
    assert r.returncode == 0 and "resumed from" in r.stdout


def test_batch_must_split_over_the_processes(tmp_path):
    r = _run(tmp_path / "odd", "--batch", "7")
    assert r.returncode != 0 and "not divisible by the 2 processes" in r.stdout
