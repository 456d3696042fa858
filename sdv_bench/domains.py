"""ROS domains for parallel workers on one host: each run's workers take free domain ids,
locked per host, so two runs side by side never share one (shared by the process pools of
sdv-benchmark and sdv-collect and by the Ray actors)."""

from __future__ import annotations


def claim_domains(base: int, n: int, last: int = 101) -> tuple[list[int], list]:
    """n ROS domain ids in base..last that no other sdv-benchmark on this host holds
    (an flock on /tmp/sdv-ros-domain-<id>.lock, held for the run): two runs started side
    by side would otherwise share domains and score each other's cars."""
    import fcntl

    ids, held = [], []
    for d in range(base, last + 1):
        f = open(f"/tmp/sdv-ros-domain-{d}.lock", "w")
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            continue
        ids.append(d)
        held.append(f)
        if len(ids) == n:
            return ids, held
    for f in held:
        f.close()
    raise RuntimeError(
        f"only {len(ids)} free ROS domains in {base}..{last} for {n} workers (another sdv-benchmark holds the rest)"
    )
