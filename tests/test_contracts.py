"""The contract (guide.contracts) against what the env, the model and the export really do."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch

from guide import contracts as C
from guide.config.env import EnvConfig
from guide.deploy.export import graph_spec
from guide.envs import make_env
from guide.networks import GuideActorCritic

N = 2


@pytest.fixture(scope="module")
def env():
    return make_env("smoke", num_envs=N, seed=0)


def _check_obs(obs: dict[str, torch.Tensor], shapes: dict[str, tuple[int, ...]]) -> None:
    assert tuple(obs) == C.OBS_KEYS
    for key, shape in shapes.items():
        assert obs[key].shape == (N, *shape), key
        assert obs[key].dtype == torch.float32, key


def test_env_observations_follow_the_table(env):
    assert env.obs_shapes == C.observation_shapes(env.cfg)
    assert tuple(env.obs_shapes) == C.OBS_KEYS
    _check_obs(env.reset(), env.obs_shapes)
    obs, *_ = env.step(torch.zeros(N, 3))
    _check_obs(obs, env.obs_shapes)
    assert obs["prop_low"].shape[-1] == C.PROPRIO_DIM == 46
    assert obs["critic_vec"].shape[-1] == C.CRITIC_VEC_DIM == 66  # layout: tests/test_env.py


def test_env_and_backend_satisfy_their_protocols(env):
    assert isinstance(env, C.VecEnv) and isinstance(env, C.EpisodeEnv)
    assert isinstance(env.locomotion, C.LocomotionBackend)


def test_derived_key_groups():
    assert C.ACTOR_KEYS == ("prop_low", "prop_high", "depth", "goal0")  # deployed graphs rely on it
    assert C.CRITIC_KEYS == ("critic_vec", "critic_maps")
    assert C.TARGET_KEYS == tuple(o.key for o in C.OBSERVATIONS if o.reader == "target")
    assert set(C.HISTORY_KEYS) <= set(C.ACTOR_KEYS) and set(C.ESTIMATOR_INPUTS) <= set(C.ACTOR_KEYS)
    assert set(C.ORACLE_KEYS) <= set(C.TARGET_KEYS) and C.ANCHOR_NAMES == ("vel", "goal", "spawn")
    assert C.observation_shapes() == C.observation_shapes(EnvConfig())


def test_model_and_export_use_the_actor_keys(env, tiny_network):
    model = GuideActorCritic(tiny_network, "full", env.obs_shapes, env.reward_groups)
    actor = model.export_actor()
    assert tuple(actor.input_names[: len(C.ACTOR_KEYS)]) == C.ACTOR_KEYS
    assert tuple(actor.anchor_names) == C.ANCHOR_NAMES
    spec = graph_spec(model, actor)
    assert spec.inputs[: len(C.ACTOR_KEYS)] == C.ACTOR_KEYS
    assert spec.obs_shapes == {k: env.obs_shapes[k] for k in C.ACTOR_KEYS}
    oracle = GuideActorCritic(tiny_network, "gt-train", env.obs_shapes).export_actor()
    assert tuple(oracle.input_names[-len(C.ORACLE_KEYS) :]) == C.ORACLE_KEYS
    members = set(C.ActorCritic.__annotations__) | {
        n for n, v in vars(C.ActorCritic).items() if not n.startswith("_") and callable(v)
    }
    members |= {n for n, v in vars(C.ActorCritic).items() if isinstance(v, property)}
    missing = sorted(m for m in members if not hasattr(model, m))
    assert not missing, missing


def test_copies_are_the_contract():
    from guide.envs import observations
    from guide.networks import ANCHOR_KEYS
    from guide.rl.dagger import DAGGER_KEYS
    from guide.rl.estimator import ESTIMATOR_KEYS
    from guide.robot import backend

    assert ANCHOR_KEYS is C.ANCHOR_KEYS
    assert backend.PROPRIO_SLICES is C.PROPRIO_SLICES and backend.PROPRIO_DIM == C.PROPRIO_DIM
    assert backend.LocomotionStep is C.LocomotionStep
    assert observations.CRITIC_VEC_SLICES is C.CRITIC_VEC_SLICES
    want = ("prop_low", "prop_high", "goal0", "vel_b", "goal_b", "spawn_b")
    assert DAGGER_KEYS == want and ESTIMATOR_KEYS == want


def test_contract_imports_neither_torch_nor_guide():
    code = (
        "import sys, guide.contracts as c\n"
        "c.observation_shapes()\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] == 'torch'\n"
        "             or (m.startswith('guide.') and m.split('.')[1] not in ('contracts', 'config')))\n"
        "print('BAD', bad)\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert "BAD []" in res.stdout
