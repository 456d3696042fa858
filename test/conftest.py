"""Shared fixtures: an isolated ROS 2 context per test (own domain id, localhost only)."""

from __future__ import annotations

import os
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.pop("ROS_LOCALHOST_ONLY", None)

_counter = [0]


def _worker() -> int:
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    return int(worker[2:]) if worker.startswith("gw") and worker[2:].isdigit() else 0


def _domain_id() -> int:
    """Domains 10..49 for ros_context, 20 per xdist worker, so parallel tests never share one."""
    _counter[0] += 1
    return 10 + _worker() * 20 + _counter[0] % 20


def reserved_domain(offset: int) -> int:
    """Domains 50..89 for tests that start their own graphs or subprocesses (offset < 20)."""
    assert 0 <= offset < 20
    return 50 + _worker() * 20 + offset


@pytest.fixture
def ros_context():
    """A fresh rclpy context on its own domain; yields (context, domain_id)."""
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    dom = _domain_id()
    rclpy.init(context=ctx, domain_id=dom)
    try:
        yield ctx, dom
    finally:
        rclpy.try_shutdown(context=ctx)


def spin_until(executor, predicate, timeout: float = 10.0, step: float = 0.02) -> bool:
    import time

    end = time.monotonic() + timeout
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=step)
        if predicate():
            return True
    return predicate()
