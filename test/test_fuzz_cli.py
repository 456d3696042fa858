"""Property-based fuzzing of every CLI's arguments (hypothesis): argument lists built
from the CLI's own options (read from its --help) and hostile values, run as real
processes in a sandbox (an empty working folder, so relative default paths point at
nothing; reserved ROS domains). Whatever the arguments, a CLI exits 0, 1 or 2 without a
traceback, or is still doing real work when the time is up (then it is stopped). The
default suite runs one generated list per CLI; `SDV_FUZZ_EXAMPLES=... -m fuzz` more."""

from __future__ import annotations

import contextlib
import io
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

pytestmark = pytest.mark.fuzz
ROOT = Path(__file__).resolve().parent.parent
N = max(3, int(os.environ.get("SDV_FUZZ_EXAMPLES", "150")) // 100)
RUN_S = 6.0
VALUES = st.sampled_from(
    [
        "0",
        "-1",
        "1",
        "2",
        "nan",
        "inf",
        "-inf",
        "1e999",
        "abc",
        "",
        "/nonexistent/x",
        "5-3",
        "0-0",
        "99999999999",
        "-",
        "x" * 300,
        "é",
        "--",
        "dense",
        "sparse",
        "a=b",
        "=",
        "1,2",
    ]
)


def console_scripts() -> dict[str, str]:
    """CLIs (not nodes) of setup.py: name -> module."""
    text = (ROOT / "setup.py").read_text()
    found = dict(re.findall(r'"(sdv-[a-z0-9-]+) = ([a-z0-9_.]+):main"', text))
    return found


CLIS = console_scripts()


def options_of(module: str) -> list[str]:
    import importlib

    mod = importlib.import_module(module)
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
        try:
            mod.main(["--help"])
        except SystemExit:
            pass
    return sorted(set(re.findall(r"(?<![\w-])(--[a-z][a-z0-9-]*)", out.getvalue())) - {"--help"})


def test_every_cli_is_found():
    assert len(CLIS) >= 25 and "sdv-say" in CLIS and "sdv-keystore" in CLIS


@pytest.mark.parametrize("cli", sorted(CLIS))
def test_any_arguments_end_in_an_exit_code_not_a_traceback(cli, tmp_path_factory):
    from conftest import reserved_domain

    exe = os.path.join(os.path.dirname(sys.executable), cli)
    if not os.path.exists(exe):
        pytest.skip("package not pip-installed in this environment")
    opts = options_of(CLIS[cli]) or ["--x"]
    extra = ["--domain-base", str(reserved_domain(12))] if "--domain-base" in opts else []
    if "--domain" in opts:
        extra += ["--domain", str(reserved_domain(12))]

    @settings(
        max_examples=N,
        deadline=None,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
    )
    @given(args=st.lists(st.one_of(st.sampled_from(opts), VALUES), min_size=1, max_size=6))
    @example(args=["--families", "0"])  # sdv-closed-loop and sdv-benchmark once raised on an unknown family
    @example(args=["--threads", "0"])  # torch.set_num_threads(0) raised in the CLIs that train or drive
    def run(args):
        cwd = tmp_path_factory.mktemp("cli")
        env = dict(
            os.environ,
            ROS_DOMAIN_ID=str(reserved_domain(12)),
            ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
            HOME=str(cwd),
            MPLBACKEND="Agg",
            PYTHONPATH=str(ROOT),
        )
        p = subprocess.Popen(
            [exe, *args, *extra],
            cwd=cwd,
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            start_new_session=True,
            stdin=subprocess.DEVNULL,
        )
        try:
            _, err = p.communicate(timeout=RUN_S)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)  # it took the arguments and started real work
            p.communicate()
            return
        assert "Traceback (most recent call last)" not in err, (args, err[-3000:])
        assert p.returncode in (0, 1, 2), (args, p.returncode, err[-2000:])

    run()


@pytest.mark.parametrize("module", ["sdv_bench.data.collect", "sdv_bench.data.dataset_bench"])
def test_a_camera_size_out_of_range_is_refused_before_any_worker_starts(module, tmp_path, capsys):
    """Found by the fuzzer: `sdv-dataset-bench --height 0` ended in a worker's traceback
    (town_sim's parameter range), `sdv-collect --height 0` in "all workers exited"."""
    import importlib

    main = importlib.import_module(module).main
    args = ["--height", "0"] + (["--out", str(tmp_path / "bags")] if module.endswith("collect") else [])
    assert main(args) == 2
    assert "camera size 200x0 outside 16..4096" in capsys.readouterr().err
    assert not (tmp_path / "bags").exists()


@pytest.mark.parametrize(
    "module, args, said",
    [
        ("sdv_bench.closed_loop", ["--threads", "0"], "--threads: must be at least 1, got 0"),
        ("sdv_bench.closed_loop", ["--seed", "-1"], "--seed: must be at least 0, got -1"),
        ("sdv_bench.closed_loop", ["--weathers", "0"], "--weathers: invalid choice: '0'"),
        ("sdv_bench.demo", ["--domain-id", "-1"], "--domain-id: must be at least 0, got -1"),
        ("sdv_bench.demo", ["--max-frames", "-1"], "--max-frames: must be at least 1, got -1"),
        ("sdv_bench.graph", ["--domain", "300"], "--domain: a ROS domain id is 0..232, got 300"),
        ("sdv_bench.graph_bench", ["--domain", "-1"], "--domain: must be at least 0, got -1"),
        ("sdv_bench.graph_bench", ["--checkpoint", "nan"], "policy checkpoint nan does not exist"),
        ("sdv_bench.graph_bench", ["--operator-key", "0"], "cannot read the operator's public key"),
        ("sdv_bench.data.dataset_bench", ["--collect-episodes", "-1"], "--collect-episodes: must be at least 0, got -1"),
        ("sdv_sim.sim_bench", ["--frames", "0"], "--frames: must be at least 1, got 0"),
        ("sdv_sim.map_cli", ["--width", "0"], "camera size 0x176 outside 16..4096"),
        ("sdv_language.classifier", ["--steps", "0"], "--steps: must be at least 1, got 0"),
        ("sdv_control.policy.training.policy", ["--threads", "-1"], "--threads: must be at least 1, got -1"),
        ("sdv_perception.train", ["--threads", "0"], "--threads: must be at least 1, got 0"),
    ],
)
def test_values_that_once_raised_a_traceback_are_refused_in_one_line(module, args, said, tmp_path, monkeypatch, capsys):
    """Each found by a fuzz run on a fresh clone or by a sweep of 0, -1 and nan over every
    CLI's valued options (2026-12-18): the value went on to the library it was meant for
    (torch.set_num_threads, rclpy's domain, numpy's seed, a camera of no pixels) and came
    back as a traceback; now argparse's one line, or the CLI's own, and exit 2."""
    import importlib

    monkeypatch.chdir(tmp_path)  # relative default paths point at nothing
    main = importlib.import_module(module).main
    try:
        code = main(args)
    except SystemExit as exc:
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err
    assert said in err and "Traceback" not in err
