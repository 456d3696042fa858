"""Where a frame's time goes in the runner: wall milliseconds per stage (the checks and
the instruction in force, the network, the landmark and stop-sign readers, the branch,
each rule, the tracker, the output), recorded only when a profile is attached, so the
runner pays one attribute test per stage otherwise (`sdv-policy-bench --profile`)."""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np


class StageProfile:
    def __init__(self) -> None:
        self.ms: dict[str, list[float]] = defaultdict(list)

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        t = time.perf_counter()
        try:
            yield
        finally:
            self.ms[name].append((time.perf_counter() - t) * 1e3)

    def clear(self) -> None:
        self.ms.clear()

    def summary(self, frames: int) -> dict[str, dict[str, float]]:
        """Per stage: mean over the frames (a stage that runs on some frames only counts 0
        on the others), p95 and the share of frames it ran on."""
        out = {}
        for name, xs in self.ms.items():
            a = np.asarray(xs)
            out[name] = {
                "mean_ms_per_frame": round(float(a.sum() / max(frames, 1)), 3),
                "p95_ms_when_run": round(float(np.percentile(a, 95)), 3),
                "share_of_frames": round(len(a) / max(frames, 1), 3),
            }
        return out
