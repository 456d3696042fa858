"""Fault injection for the tests of dead workers: a worker that starts episode NAME, with
<ENV>=NAME:<marker file> set and the marker not there yet, creates the marker and dies at
once (os._exit), the first time only, so a test sees a worker die mid-run and the run
recover."""

from __future__ import annotations

import os
from pathlib import Path

BENCH_KILL_ONCE = "SDV_BENCH_KILL_ONCE"  # the benchmark's resume test
COLLECT_KILL_ONCE = "SDV_COLLECT_KILL_ONCE"  # the collection's dead-worker test


def maybe_die(name: str, env: str) -> None:
    spec = os.environ.get(env, "")
    if spec and spec.split(":", 1)[0] == name and not os.path.exists(spec.split(":", 1)[1]):
        Path(spec.split(":", 1)[1]).touch()
        os._exit(9)
