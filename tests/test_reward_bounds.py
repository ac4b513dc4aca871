"""Reward terms stay finite and bounded for any finite action (the raw action can be huge)."""

from __future__ import annotations

import pytest
import torch

from guide.config.env import RewardConfig
from guide.envs import make_env
from guide.envs import rewards as R

HUGE = [
    [1e30, -1e30, 3e38],
    [-1e30, 3e38, -3e38],
    [3e38, 0.0, 1e30],
]


def test_env_reward_terms_bounded_under_huge_actions():
    env = make_env("smoke", num_envs=3, seed=0)
    env.reset()
    cfg = env.cfg.reward
    # the overspeed cap: sum over the huge axes of ((clip - lambda) a_max_i)^2, per env
    huge = torch.tensor(HUGE) != 0
    cap = ((R.OVERSPEED_CLIP - cfg.overspeed_lambda) * env.a_max * huge).square().sum(-1)
    for sign in (1.0, -1.0, 1.0):
        _, rewards, _, _, extras = env.step(sign * torch.tensor(HUGE))
        for name, v in extras["terms"].items():
            assert torch.isfinite(v).all(), name
            assert float(v.abs().max()) < 1e3, (name, v)
        for group, v in rewards.items():
            assert torch.isfinite(v).all() and float(v.abs().max()) < 1e3, group
        over = extras["terms"]["command_overspeed"]
        torch.testing.assert_close(over, cfg.command_overspeed * cap, rtol=1e-5, atol=0.0)
    assert float(env.cmd.abs().max()) <= float(env.a_max.max())  # the command was clipped


def test_overspeed_is_flat_past_the_clip_and_unchanged_below_it():
    cfg = RewardConfig()
    a_max = torch.tensor([[1.0, 0.5, 0.8]])

    def overspeed(raw):
        ctx = R.RewardContext(
            **{f: torch.zeros(1) for f in ("d_euc", "d_euc_best", "d_euc0", "d_cell",
                                           "d_cell_best", "d_cell0", "yaw_error")},
            complete=torch.zeros(1, dtype=torch.bool), fell=torch.zeros(1, dtype=torch.bool),
            collided=torch.zeros(1, dtype=torch.bool), reachable=torch.zeros(1, dtype=torch.bool),
            cmd=torch.zeros(1, 3), cmd_prev=torch.zeros(1, 3), raw_action=torch.tensor([raw]),
            a_max=a_max, lin_vel_b=torch.zeros(1, 3), ang_vel_b=torch.zeros(1, 3),
            gravity_b=torch.zeros(1, 3), joint_acc=torch.zeros(1, 12), torques=torch.zeros(1, 12),
        )  # fmt: skip
        return float(R.command_overspeed(ctx, cfg)[0])

    lam, clip = cfg.overspeed_lambda, R.OVERSPEED_CLIP
    assert overspeed([2.0, 0.0, 0.0]) == pytest.approx((2.0 - lam) ** 2)
    top = sum(((clip - lam) * a) ** 2 for a in (1.0, 0.5, 0.8))
    assert overspeed([1e30, -3e38, 20.0]) == pytest.approx(top)
    assert overspeed([clip, -clip * 0.5, clip * 0.8]) == pytest.approx(top)
