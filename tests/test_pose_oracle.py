"""The pose-override diagnostic's inverse of the anchors' geometry (benchmarks/pose_oracle.py)."""

from __future__ import annotations

import sys
from pathlib import Path

import torch

from guide.networks.odometry import anchors_from_pose

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from pose_oracle import true_pose  # noqa: E402


def test_true_pose_inverts_the_spawn_anchor():
    g = torch.Generator().manual_seed(0)
    pose = torch.cat([4 * torch.rand(64, 2, generator=g) - 2, 6 * torch.rand(64, 1, generator=g) - 3], -1)
    _, spawn_b = anchors_from_pose(pose, torch.zeros(64, 3))
    torch.testing.assert_close(true_pose(spawn_b), pose, atol=1e-5, rtol=0)
