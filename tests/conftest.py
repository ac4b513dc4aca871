"""Shared tiny test inputs, built from the contract (``guide.contracts``).

- :data:`OBS_SHAPES` / fixture ``obs_shapes``: the observation shapes of the ``smoke`` env
  preset (what the env tests build), ``guide.contracts.observation_shapes``;
- :data:`TINY_NETWORK` / fixture ``tiny_network``: the ``small`` network preset's structure at
  small widths, so every model test runs in well under a second;
- :func:`random_obs` / fixture ``obs_batch``: a standard-normal observation batch of those
  shapes;
- :func:`save_tiny_checkpoint`: an untrained tiny model saved as a training checkpoint (what
  ``guide export`` / ``load_policy`` read).

Test modules that need them at import time (default arguments, helpers) import them as
``from conftest import ...``, as they import ``test_rl_dummies``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping

import pytest
import torch

from guide.config.env import ENV_PRESETS
from guide.config.networks import NETWORK_PRESETS
from guide.contracts import observation_shapes

OBS_SHAPES: dict[str, tuple[int, ...]] = observation_shapes(ENV_PRESETS["smoke"])
"""Observation key -> shape without the batch dim: ``prop_low (10, 46)``, ``prop_high (20, 46)``,
``depth (8, 30, 43)``, ``goal0 (3,)``, ``critic_vec (66,)``, ``critic_maps (2, 60, 60)``,
``vel_b`` / ``goal_b`` / ``spawn_b`` ``(3,)``."""

TINY_NETWORK = dataclasses.replace(
    NETWORK_PRESETS["small"],
    prop_dim=16,
    prop_heads=2,
    prop_gru_dim=24,
    anchor_hidden=(16,),
    depth_channels=(4, 8, 8),
    depth_dim=16,
    depth_heads=2,
    spatial_gru_dim=20,
    actor_hidden=(32,),
    critic_hidden=(32,),
    critic_vec_dim=16,
    map_channels=(4, 8, 8),
    map_dim=16,
)
"""A ``NetworkConfig`` with the presets' structure and small widths."""


def random_obs(
    batch: int | tuple[int, ...],
    gen: torch.Generator,
    shapes: Mapping[str, tuple[int, ...]] = OBS_SHAPES,
) -> dict[str, torch.Tensor]:
    """``{key: (*batch, *shape)}`` standard-normal tensors of every key of ``shapes``, drawn
    in key order from ``gen``; ``batch`` is ``B`` or leading dims such as ``(T, B)``."""
    lead = (batch,) if isinstance(batch, int) else tuple(batch)
    return {k: torch.randn(*lead, *s, generator=gen) for k, s in shapes.items()}


@pytest.fixture(scope="session")
def obs_shapes() -> dict[str, tuple[int, ...]]:
    """:data:`OBS_SHAPES` (a copy)."""
    return dict(OBS_SHAPES)


@pytest.fixture(scope="session")
def tiny_network():
    """:data:`TINY_NETWORK`."""
    return TINY_NETWORK


@pytest.fixture
def obs_batch() -> Callable[..., dict[str, torch.Tensor]]:
    """:func:`random_obs`: ``obs_batch(batch, gen, shapes=OBS_SHAPES)``."""
    return random_obs


def save_tiny_checkpoint(path, variant: str = "no-spawn", iteration: int = 3):
    """Save an untrained :data:`TINY_NETWORK` model of ``variant`` as a training checkpoint at
    ``path`` (atomic); returns the path."""
    from guide.config.base import to_dict
    from guide.config.rl import TrainConfig
    from guide.networks import GuideActorCritic
    from guide.rl.checkpoint import FORMAT_VERSION, atomic_save

    cfg = TrainConfig(network=TINY_NETWORK, variant=variant)
    model = GuideActorCritic(TINY_NETWORK, variant, OBS_SHAPES)
    payload = {
        "format_version": FORMAT_VERSION,
        "iteration": iteration,
        "model": model.state_dict(),
        "optimizer": {},
        "config": to_dict(cfg),
        "rng": {},
        "meta": {
            "obs_shapes": {k: list(v) for k, v in OBS_SHAPES.items()},
            "value_groups": ["sparse", "dense"],
        },
    }
    atomic_save(payload, path)
    return path
