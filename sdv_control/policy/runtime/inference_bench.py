"""sdv-policy-bench: policy inference latency per frame, as the node runs it
(`PolicyRunner.act`: input checks, 4-channel tensor, network, head read-out), on real
frames of a bag, with one torch thread. Run it under `taskset -c 0` for one core. Also
times the training step (samples/s) of the same configuration."""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

import numpy as np
import torch

from sdv_base.cli import HelpFormatter, one_line_errors
from sdv_control.policy.network.checkpoint import MAIN_DRIVER, PolicyCheckpointError
from sdv_control.policy.runtime.config import DEFAULT_DECISION, RunnerConfig
from sdv_control.policy.runtime.runner import PolicyRunner


@one_line_errors("sdv-policy-bench")
def main(argv: list[str] | None = None) -> int:  # noqa: C901 (over the cap of 15: to split, issue 34)
    ap = argparse.ArgumentParser(prog="sdv-policy-bench", description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--checkpoint", default=MAIN_DRIVER, help="policy checkpoint (default: the shipped main driver, memory.pt)")
    ap.add_argument("--bag", default="bags/sample", help="bag folder whose frames are fed")
    ap.add_argument("--frames", type=int, default=300, help="frames timed")
    ap.add_argument("--train-steps", type=int, default=8, help="timed training steps (0 = skip)")
    ap.add_argument("--batch", type=int, default=64, help="batch of the timed training steps")
    ap.add_argument("--decision", default=None, help="memory policy decision mode (default: the runner's)")
    ap.add_argument("--instruction", default="take the second right", help="the instruction in force")
    ap.add_argument(
        "--profile", action="store_true", help="also time every stage of the runner (checks, network, readers, rules, tracker)"
    )
    ap.add_argument("--json", help="also write the figures to this JSON file")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    try:
        runner = PolicyRunner(RunnerConfig.build(a.checkpoint, a.decision or DEFAULT_DECISION, threads=1))
    except (PolicyCheckpointError, ValueError) as exc:  # a wrong checkpoint, decision or reader
        print(f"sdv-policy-bench: {exc}")
        return 2
    from sdv_data.dataset import BagDataset
    from sdv_perception.classes import merge

    try:
        ds = BagDataset(a.bag)
    except FileNotFoundError as exc:  # found by fuzzing the CLIs: was a traceback
        print(f"sdv-policy-bench: {exc}", file=sys.stderr)
        return 2
    if not len(ds):
        print(f"sdv-policy-bench: no frames in {a.bag}", file=sys.stderr)
        return 2
    rng = np.random.default_rng(0)
    emb = rng.standard_normal(128).astype(np.float32) * 0.3
    lat = []
    if a.profile and isinstance(runner, PolicyRunner):
        from sdv_control.policy.runtime.profile import StageProfile

        runner.profile = StageProfile()
    for i in range(a.frames + 20):
        if i == 20 and runner.profile is not None:
            runner.profile.clear()  # the warm-up frames are not timed
        ep, k = ds.locate(int(i % len(ds)))
        rgb, seg = np.asarray(ep.arrays["rgb"][k]), merge(ep.arrays["semantic"][k])
        t = time.perf_counter()
        out = runner.act(
            rgb,
            seg,
            float(ep.arrays["speed"][k]),
            emb,
            runner.encoder_identity,
            yaw=float(ep.arrays["yaw"][k]),
            instruction_text=a.instruction,
        )
        if i >= 20:
            lat.append((time.perf_counter() - t) * 1e3)
        if not out.ok:
            print(f"sdv-policy-bench: frame refused: {out.reason}")
            return 1
    res = {
        "checkpoint": a.checkpoint,
        "decision": runner.decision if hasattr(runner, "decision") else None,
        "instruction": a.instruction,
        "frames": len(lat),
        "infer_ms_mean": round(float(np.mean(lat)), 2),
        "infer_ms_p95": round(float(np.percentile(lat, 95)), 2),
        "threads": 1,
    }
    if runner.profile is not None:
        res["stages"] = runner.profile.summary(len(lat))
    if a.train_steps:
        from sdv_control.policy.network.model import ModelV2

        model = ModelV2(runner.model.cfg).to(memory_format=torch.channels_last)  # type: ignore[call-overload]
        opt = torch.optim.AdamW(model.parameters())
        x = torch.randn(a.batch, 4, runner.height, runner.width).contiguous(memory_format=torch.channels_last)
        s = torch.rand(a.batch) * 10
        e: Any = torch.randn(a.batch, 128)
        cond = runner.model.cfg.conditioning
        if cond == "memory":  # embedding, progress, the branch (teacher forcing, as in training)
            from sdv_control.policy.network.inputs import PROGRESS_DIM

            e = (e, torch.zeros(a.batch, PROGRESS_DIM), torch.randint(0, 5, (a.batch,)))
        elif cond == "command":
            e = torch.randint(0, 5, (a.batch,))
        elif cond == "goal":
            e = torch.randn(a.batch, 3)
        elif cond == "none":
            e = None
        for threads in (1, 2):
            torch.set_num_threads(threads)
            for j in range(a.train_steps + 2):
                if j == 2:
                    t = time.perf_counter()
                p = model(x, s, e)
                loss = sum(v.float().mean() for v in p.values())
                opt.zero_grad()
                loss.backward()
                opt.step()
            res[f"train_samples_per_s_{threads}_threads"] = round(a.batch * a.train_steps / (time.perf_counter() - t), 1)
    print(json.dumps(res))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
