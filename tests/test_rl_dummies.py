"""A tiny env and a tiny recurrent policy that follow the guide env / network protocols.

Shared by the trainer tests (``from test_rl_dummies import ...``); the tests in this file check
that the dummies themselves honour the protocol the trainer relies on.
"""

from __future__ import annotations

import dataclasses

import torch
from torch import nn

from guide.config.rl import PPOConfig, RunnerConfig


class DummyEnv:
    """rsl_rl-style point-mass goal reaching: obs ``x (N,4)`` = [pos, goal], anchor target
    ``vel_b (N,3)``; ``sparse`` = 1 on reaching the goal (terminated), ``dense`` = progress;
    truncation after ``max_steps``. ``nan_after`` makes rewards NaN from that step on."""

    reward_groups = ("sparse", "dense")

    def __init__(self, num_envs=8, seed=0, max_steps=10, device="cpu", nan_after=None):
        self.num_envs, self.device, self.max_steps, self.nan_after = (
            num_envs,
            torch.device(device),
            max_steps,
            nan_after,
        )
        self.obs_shapes = {"x": (4,), "vel_b": (3,)}
        self.gen = torch.Generator().manual_seed(seed)
        self.pos, self.goal = torch.zeros(num_envs, 2), torch.zeros(num_envs, 2)
        self.t, self.steps, self.vel = (
            torch.zeros(num_envs, dtype=torch.long),
            0,
            torch.zeros(num_envs, 3),
        )

    def _reset(self, ids):
        self.pos[ids] = torch.rand(len(ids), 2, generator=self.gen) * 2 - 1
        self.goal[ids] = torch.rand(len(ids), 2, generator=self.gen) * 2 - 1
        self.t[ids] = 0

    def _obs(self):
        return {"x": torch.cat([self.pos, self.goal], -1), "vel_b": self.vel.clone()}

    def reset(self):
        self._reset(torch.arange(self.num_envs))
        return self._obs()

    def step(self, action):
        d0 = (self.goal - self.pos).norm(dim=-1)
        move = action[:, :2].clamp(-1, 1) * 0.2
        self.pos += move
        self.vel = torch.cat([move / 0.1, action[:, 2:3]], -1)
        d1 = (self.goal - self.pos).norm(dim=-1)
        self.t += 1
        self.steps += 1
        terminated = d1 < 0.2
        truncated = (self.t >= self.max_steps) & ~terminated
        rewards = {"sparse": terminated.float(), "dense": d0 - d1}
        if self.nan_after is not None and self.steps > self.nan_after:
            rewards["dense"] = rewards["dense"] * float("nan")
        done = terminated | truncated
        extras = {
            "terms": {"reach": rewards["sparse"], "progress": rewards["dense"]},
            "time_outs": truncated,
            "episode": {"success": terminated[done].float()},
            "log": {"level": 0.5},
        }
        self._reset(done.nonzero().flatten())
        return self._obs(), rewards, terminated, truncated, extras

    def state_dict(self):
        return {
            "gen": self.gen.get_state(),
            "pos": self.pos.clone(),
            "goal": self.goal.clone(),
            "t": self.t.clone(),
            "steps": self.steps,
            "vel": self.vel.clone(),
        }

    def load_state_dict(self, s):
        self.gen.set_state(s["gen"])
        self.pos, self.goal, self.t, self.steps, self.vel = (
            s["pos"].clone(),
            s["goal"].clone(),
            s["t"].clone(),
            int(s["steps"]),
            s["vel"].clone(),
        )


@dataclasses.dataclass
class ActOut:
    action: torch.Tensor
    log_prob: torch.Tensor
    mean: torch.Tensor
    anchors: dict
    state: dict


@dataclasses.dataclass
class EvalOut:
    mean: torch.Tensor
    log_std: torch.Tensor
    log_prob: torch.Tensor
    entropy: torch.Tensor
    anchors: dict
    values: torch.Tensor


class TinyPolicy(nn.Module):
    """GRU actor (hidden ``h``, batch-first state), a velocity anchor head, ``G`` critics.

    Declares what the trainer reads (as ``GuideActorCritic`` does): it samples from torch's
    global RNG and has no depth-feature cache."""

    samples_with_generator = False
    has_depth_cache = False

    def __init__(self, groups=2, hidden=8):
        super().__init__()
        self.hidden = hidden
        self.gru = nn.GRUCell(4, hidden)
        self.mu = nn.Linear(hidden + 3, 3)
        self.vel_head = nn.Linear(hidden, 3)
        self.log_std = nn.Parameter(torch.full((3,), -0.5))
        self.critic = nn.Sequential(nn.Linear(4, 16), nn.Tanh(), nn.Linear(16, groups))

    def initial_state(self, batch, device):
        return {"h": torch.zeros(batch, self.hidden, device=device)}

    def reset_state(self, state, done):
        return {"h": state["h"] * (~done.bool()).unsqueeze(-1)}

    def detach_state(self, state):
        return {k: v.detach() for k, v in state.items()}

    def _head(self, h):
        vel = self.vel_head(h)
        return self.mu(torch.cat([h, vel], -1)), {"vel": vel, "goal": None, "spawn": None}

    def act(self, obs, state, deterministic=False):
        h = self.gru(obs["x"], state["h"])
        mean, anchors = self._head(h)
        dist = torch.distributions.Normal(mean, self.log_std.exp())
        action = mean if deterministic else dist.sample()
        return ActOut(action, dist.log_prob(action).sum(-1), mean, anchors, {"h": h})

    def evaluate(self, obs_seq, state0, done_prev, actions):
        h, hs = state0["h"], []
        for t in range(obs_seq["x"].shape[0]):
            h = self.gru(obs_seq["x"][t], h * (~done_prev[t]).unsqueeze(-1))
            hs.append(h)
        hs = torch.stack(hs)
        mean, anchors = self._head(hs)
        log_std = self.log_std.expand_as(mean)
        ent = torch.distributions.Normal(mean, log_std.exp()).entropy().sum(-1)
        log_prob = torch.distributions.Normal(mean, log_std.exp()).log_prob(actions).sum(-1)
        return EvalOut(mean, log_std, log_prob, ent, anchors, self.value(obs_seq))

    def value(self, obs):
        return self.critic(obs["x"])

    def estimation_loss(self, anchors, obs):
        loss = (anchors["vel"] - obs["vel_b"]).square().sum(-1).mean()
        return loss, {"vel": loss.detach()}


def small_cfgs(**ppo_kw):
    ppo = PPOConfig(num_steps=6, num_mini_batches=2, num_epochs=2, **ppo_kw)
    runner = RunnerConfig(
        num_envs=8, iterations=2, save_interval=1, progress=False, tensorboard=False
    )
    return ppo, runner


def test_dummy_env_protocol():
    env = DummyEnv(num_envs=4, max_steps=3)
    obs = env.reset()
    assert obs["x"].shape == (4, 4)
    for _ in range(3):
        obs, rew, term, trunc, extras = env.step(torch.zeros(4, 3))
    assert set(rew) == set(env.reward_groups)
    assert term.shape == trunc.shape == (4,) and not (term & trunc).any()
    assert (extras["time_outs"] == trunc).all()
    assert (env.t < 3).all()  # every env that ended was reset


def test_tiny_policy_replay_matches_act():
    torch.manual_seed(0)
    pol = TinyPolicy()
    env = DummyEnv(num_envs=3, max_steps=2)
    obs, state = env.reset(), pol.initial_state(3, "cpu")
    state0, xs, acts, lps, dps = state, [], [], [], []
    done = torch.ones(3, dtype=torch.bool)
    for _ in range(5):
        out = pol.act(obs, state)
        xs.append(obs["x"])
        acts.append(out.action)
        lps.append(out.log_prob)
        dps.append(done)
        obs, _, term, trunc, _ = env.step(out.action)
        done = term | trunc
        state = pol.reset_state(out.state, done)
    ev = pol.evaluate({"x": torch.stack(xs)}, state0, torch.stack(dps), torch.stack(acts))
    torch.testing.assert_close(ev.log_prob, torch.stack(lps))


class TinyPolicyGen(TinyPolicy):
    """Like :class:`TinyPolicy` but draws its action noise from a given generator (as
    ``GuideActorCritic.act(..., generator=)`` does)."""

    samples_with_generator = True

    def act(self, obs, state, deterministic=False, generator=None):
        h = self.gru(obs["x"], state["h"])
        mean, anchors = self._head(h)
        std = self.log_std.exp()
        noise = torch.randn(mean.shape, generator=generator)
        action = mean if deterministic else mean + std * noise
        dist = torch.distributions.Normal(mean, std)
        return ActOut(action, dist.log_prob(action).sum(-1), mean, anchors, {"h": h})
