"""`--backend ray` for sdv-collect and sdv-benchmark: episodes as Ray tasks.

Each Ray actor holds one lockstep graph (the same CollectionWorker / BenchWorker the
local process pool runs) and is handed one episode at a time, so a graph is built once
per worker, not once per episode; an actor that dies has its episode handed to a new
one. Without `--address` a local Ray instance is started with one CPU per worker;
`--address auto` (or `ray://host:port`, `host:port`) joins an existing cluster, whose
nodes must have sdv installed (the same checkout or wheel, and the checkpoints the run
names at the same paths).

ROS domains: an actor takes the lowest free domain from the run's base on its own host,
locked with an flock per domain in /tmp (`claim_domains`), so two actors, or two runs,
on one host never share one; across hosts the graphs discover on localhost only
(ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST is put into every actor's environment), so equal
domain ids on different hosts never meet.

Bags: an actor on the driver's host writes into the output folder directly; an actor on
another host writes into a local staging folder and sends the finished bag's files back,
which the driver writes through `.partial/` and renames into place, as the recorder
does. `--shared-fs` says the output folder is on a filesystem every node sees (NFS): then
every actor writes there directly. Resume is the driver's, as with the process pool: a
complete bag (or scored episode) is never redone, a half-written one is.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any, Protocol

from sdv_bench.domains import claim_domains

ENV = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
PASSED_ON = ("SDV_RAY_SHIP_BAGS", "SDV_BENCH_KILL_ONCE")  # test hooks that reach the actors


class Job(Protocol):
    """What one kind of run does on an actor (benchmark.BenchJob, collect.CollectJob): the
    run's module hands it to `run`, so this backend imports neither."""

    def make(self, domain: int, kwargs: dict, local: bool) -> Any:
        """The worker (one lockstep graph) on ROS domain `domain`; `local`: the actor shares
        the driver's filesystem."""

    def run(self, worker: Any, item: dict, local: bool) -> dict:
        """One item's result, never an exception."""

    def close(self, worker: Any, local: bool) -> None: ...


class EpisodeActor:
    """One graph on one host, running `job`'s items."""

    def __init__(self, job: Job, kwargs: dict, domain_base: int, driver_node: str, shared_fs: bool):
        import ray

        os.environ.update(ENV)
        ids, self._locks = claim_domains(domain_base, 1)
        self.domain = ids[0]
        self.job = job
        self.node = ray.get_runtime_context().get_node_id()
        # SDV_RAY_SHIP_BAGS=1: behave as on another host (stage and ship the bags back)
        # even on the driver's own, so one machine can test that path
        self.local = (shared_fs or self.node == driver_node) and os.environ.get("SDV_RAY_SHIP_BAGS") != "1"
        self.worker = job.make(self.domain, kwargs, self.local)

    def where(self) -> dict:
        return {"node": self.node, "domain": self.domain, "local": self.local}

    def run(self, item: dict) -> dict:
        return self.job.run(self.worker, item, self.local)

    def close(self) -> None:
        self.job.close(self.worker, self.local)
        for f in self._locks:
            f.close()


def start(address: str | None, workers: int) -> None:
    try:
        import ray
    except ImportError:
        raise RuntimeError("--backend ray needs the ray package (pip install ray==2.58.0)") from None
    if ray.is_initialized():
        return
    env = dict(ENV, **{k: os.environ[k] for k in PASSED_ON if k in os.environ})
    kwargs: dict[str, Any] = dict(include_dashboard=False, log_to_driver=False, runtime_env={"env_vars": env})
    try:
        if address:
            ray.init(address=address, **kwargs)
        else:
            ray.init(num_cpus=workers, **kwargs)
    except (ValueError, ConnectionError, RuntimeError, TimeoutError) as exc:  # found by the CLI fuzzing
        where = f"the Ray cluster at {address!r}" if address else "a local Ray instance"
        raise RuntimeError(f"cannot start or join {where}: {str(exc).splitlines()[0] if str(exc) else exc!r}") from None


def run(
    job: Job,
    items: list[dict],
    kwargs: dict,
    workers: int,
    domain_base: int,
    address: str | None,
    shared_fs: bool,
    on_result: Callable[[dict], None],
    on_restart: Callable[[dict], None] | None = None,
    max_restarts: int = 10,
) -> list[dict]:
    """Hand every item to one of `workers` actors, one at a time each; on_result gets
    each result as it comes (in completion order). Returns where each actor ran."""
    import ray
    from ray.exceptions import RayActorError

    start(address, workers)
    driver = ray.get_runtime_context().get_node_id()
    Actor: Any = ray.remote(num_cpus=1, max_restarts=0)(EpisodeActor)
    n = max(1, min(workers, len(items)))
    pending = list(items)
    actors = {i: Actor.remote(job, kwargs, domain_base, driver, shared_fs) for i in range(n)}
    where = ray.get([a.where.remote() for a in actors.values()])
    inflight: dict = {}

    def feed(i: int) -> None:
        if pending:
            item = pending.pop(0)
            inflight[actors[i].run.remote(item)] = (i, item)

    for i in actors:
        feed(i)
    restarts = 0
    try:
        while inflight:
            ready, _ = ray.wait(list(inflight), num_returns=1)
            ref = ready[0]
            i, item = inflight.pop(ref)
            try:
                r = ray.get(ref)
            except RayActorError:
                restarts += 1
                if restarts > max_restarts:
                    raise RuntimeError("Ray workers keep dying; stopping (finished episodes are kept)") from None
                if on_restart:
                    on_restart(item)
                pending.insert(0, item)
                actors[i] = Actor.remote(job, kwargs, domain_base, driver, shared_fs)
                feed(i)
                continue
            on_result(r)
            feed(i)
    finally:
        for a in actors.values():
            try:
                ray.get(a.close.remote(), timeout=30)
            except Exception:  # noqa: BLE001 - an actor already gone
                pass
            ray.kill(a)
    return where
