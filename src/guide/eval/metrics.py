"""Benchmark metrics from per-episode logs (the paper's SR, AT, CR, MTE and FD).

An episode log is a dict of equal-length 1-D numpy arrays, one entry per episode:

==================  =======  =============================================================
key                 dtype    meaning
==================  =======  =============================================================
``success``         bool     reached the goal (within the success radius) before timeout
``duration_s``      float    episode duration [s] (timeouts: the time limit)
``collided``        bool     at least one body collision during the episode
``final_distance``  float    Euclidean distance to the goal at the end [m]
``path_length``     float    distance walked [m]
``steps``           int      policy steps in the episode
``err_target_sum``  float    sum over steps of ``|g_hat_xy - g_xy|`` [m] (optional)
``err_spawn_sum``   float    sum over steps of ``|s_hat_xy - s_xy|`` [m] (optional)
``err_vel_sum``     float    sum over steps of ``|v_hat - v|`` [m/s] (optional)
``fd``              float    deployment mode: true distance when the robot halted on its own
                             estimate (or at timeout) [m]; NaN when not measured (optional)
``layout``          int      layout index (optional)
==================  =======  =============================================================

MTE is averaged over all policy steps of all episodes (step-weighted), as in the paper.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

REQUIRED = ("success", "duration_s", "collided", "final_distance", "steps")


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion, as fractions in [0, 1]."""
    if n <= 0:
        return (float("nan"), float("nan"))
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def validate_log(log: Mapping[str, np.ndarray]) -> int:
    """Check an episode log; return its number of episodes. Raises ValueError when malformed."""
    missing = [k for k in REQUIRED if k not in log]
    if missing:
        raise ValueError(f"episode log misses {missing}; required keys: {list(REQUIRED)}")
    lengths = {k: np.asarray(v).shape for k, v in log.items()}
    sizes = {s[0] if len(s) == 1 else None for s in lengths.values()}
    if len(sizes) != 1 or None in sizes:
        raise ValueError(f"episode log entries must be 1-D of equal length, got {lengths}")
    return int(sizes.pop())


def summarize(log: Mapping[str, np.ndarray], timeout_s: float = 60.0) -> dict[str, float | None]:
    """Metrics of one setting: ``sr``/``cr`` in %, ``at_s`` [s], ``mte_*`` [m, m, m/s], ``fd_m``.

    Absent optional metrics are ``None``. ``sr_ci`` is the 95 % Wilson interval of SR in %.
    """
    n = validate_log(log)
    if n == 0:
        raise ValueError("episode log is empty")
    success = np.asarray(log["success"], dtype=bool)
    duration = np.minimum(np.asarray(log["duration_s"], dtype=np.float64), timeout_s)
    duration = np.where(success, duration, timeout_s)
    steps = np.asarray(log["steps"], dtype=np.float64)
    total_steps = float(steps.sum())

    def mte(key: str) -> float | None:
        if key not in log or total_steps == 0:
            return None
        return float(np.asarray(log[key], dtype=np.float64).sum() / total_steps)

    fd = None
    if "fd" in log:
        vals = np.asarray(log["fd"], dtype=np.float64)
        vals = vals[np.isfinite(vals)]
        fd = float(vals.mean()) if vals.size else None
    lo, hi = wilson_interval(int(success.sum()), n)
    layouts = int(np.unique(np.asarray(log["layout"])).size) if "layout" in log else None
    return {
        "sr": 100.0 * float(success.mean()),
        "sr_ci": [100.0 * lo, 100.0 * hi],
        "at_s": float(duration.mean()),
        "cr": 100.0 * float(np.asarray(log["collided"], dtype=bool).mean()),
        "mte_target_m": mte("err_target_sum"),
        "mte_spawn_m": mte("err_spawn_sum"),
        "mte_velocity_mps": mte("err_vel_sum"),
        "fd_m": fd,
        "final_distance_m": float(np.asarray(log["final_distance"], dtype=np.float64).mean()),
        "path_length_m": (
            float(np.asarray(log["path_length"], dtype=np.float64).mean())
            if "path_length" in log
            else None
        ),
        "episodes": n,
        "layouts": layouts,
    }


def concat_logs(logs: list[Mapping[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Concatenate episode logs with the same keys."""
    if not logs:
        raise ValueError("no episode logs to concatenate")
    keys = set(logs[0])
    for other in logs[1:]:
        if set(other) != keys:
            raise ValueError(f"episode logs have different keys: {sorted(keys)} vs {sorted(other)}")
    return {k: np.concatenate([np.asarray(lg[k]) for lg in logs]) for k in sorted(keys)}
