"""The ONNX runner driving the simulated env (batch 1, no depth noise) reproduces the torch
policy's episode: same actions within 1e-4 over >= 50 steps."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from conftest import TINY_NETWORK as TINY
from guide.config.rl import TrainConfig
from guide.deploy.closed_loop import run_closed_loop
from guide.deploy.export import export_onnx
from guide.envs import make_env
from guide.networks import GuideActorCritic

NO_DEPTH_NOISE = {
    "depth_noise.gaussian": False,
    "depth_noise.dropout": False,
    "depth_noise.quantize": False,
}


def factory(seed: int):
    return lambda: make_env("smoke", num_envs=1, seed=seed, device="cpu", **NO_DEPTH_NOISE)


@pytest.mark.parametrize("seed", [3])
def test_runner_reproduces_torch_episode_in_closed_loop(tmp_path, seed):
    env = factory(seed)()
    torch.manual_seed(seed)
    model = GuideActorCritic(TINY, "full", env.obs_shapes, env.reward_groups).eval()
    with torch.no_grad():  # O(1) actions that depend on the observations
        model.actor[-1].weight.mul_(100.0)
        model.actor[-1].bias.copy_(torch.tensor([0.4, 0.0, 0.1]))
        model.anchor_heads["goal"][-1].bias.add_(torch.tensor([3.0, 0.0, 0.0]))
    cfg = TrainConfig(env=env.cfg, network=TINY, variant="full")
    path = tmp_path / "policy.onnx"
    export_onnx(model, cfg, path, git=("test", False))
    res = run_closed_loop(model, path, factory(seed), steps=60)
    assert res.steps >= 50, res
    assert res.faults == 0 and res.halted_at is None
    assert res.max_action_diff < 1e-4, res.max_action_diff
    assert res.max_cmd_diff < 1e-4
    assert res.max_obs_diff["prop_low"] == 0.0 and res.max_obs_diff["prop_high"] == 0.0
    assert res.max_obs_diff["depth"] < 1e-6  # numpy vs torch average pool rounding
    # the policy really moved the robot with varying commands
    assert np.ptp(res.torch_actions, axis=0).max() > 0.05
