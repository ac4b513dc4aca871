"""The benchmark diagnostics' per-episode arithmetic (``benchmarks/recorded_episodes.py``,
``benchmarks/timeout_anatomy.py``)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from recorded_episodes import per_episode  # noqa: E402
from timeout_anatomy import episode_summary  # noqa: E402


def test_timeout_summary_of_a_drive_a_stop_and_a_turn_in_place():
    dt = 0.1
    # 10 steps straight at 0.5 m/s, 5 standing, 5 turning at 1 rad/s
    x = np.concatenate([np.arange(11) * 0.05, np.full(9, 0.5)])
    xy = np.stack([x, np.zeros(20)], -1)
    yaw = np.concatenate([np.zeros(15), np.arange(1, 6) * 0.1])
    goal = np.stack([2.0 - x, np.zeros(20)], -1)  # the goal 2 m ahead of the start, base frame
    ep = {"xy": xy, "yaw": yaw, "goal": goal, "goal_hat": goal + [0.3, 0.4],
          "detour": np.arange(20) < 4}  # fmt: skip
    s = episode_summary(ep, dt)
    assert s["duration_s"] == pytest.approx(2.0)
    assert s["path_m"] == pytest.approx(0.5)
    assert (s["closest_m"], s["final_m"]) == pytest.approx((1.5, 1.5))
    assert s["estimate_error_m"] == pytest.approx(0.5)
    assert s["cells"] == 1  # 0.5 m inside one 0.7 m cell
    # 19 step-to-step motions: 10 fast, 5 turning in place (14 -> 19), 4 standing
    assert (s["fast"], s["spin"], s["stand"]) == pytest.approx((10 / 19, 5 / 19, 4 / 19))
    assert s["detour"] == pytest.approx(0.2)


def test_recorded_rows_are_cut_into_episodes_over_their_active_steps():
    # two envs over 6 steps: env 0 plays episode 0 then 2; env 1 plays 1, idles, then none (-1)
    ep = torch.tensor([[0, 1], [0, 1], [0, 1], [2, 1], [2, -1], [2, -1]])
    active = torch.tensor([[1, 1], [1, 1], [1, 0], [1, 0], [1, 0], [0, 0]], dtype=torch.bool)
    rows = [{"episode": ep[t], "active": active[t], "x": torch.tensor([t, 10 + t])}
            for t in range(6)]  # fmt: skip
    got = {e: d["x"].tolist() for e, d in per_episode(rows)}
    assert got == {0: [0, 1, 2], 2: [3, 4], 1: [10, 11]}
