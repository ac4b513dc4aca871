"""The goal-initialized navigation environment.

``make_env(preset, num_envs, seed, device, **overrides) -> NavEnv`` is the stable entry point::

    from guide.envs import make_env
    env = make_env("default", num_envs=64, seed=0, device="cpu", **{"reward.collision": -10.0})
    obs = env.reset()
    obs, rewards, terminated, truncated, extras = env.step(action)  # action (N, 3) raw twist

Fixed episodes (benchmarks, evaluation; curricula off)::

    from guide.envs import EpisodeSpec, sample_episodes
    eps = sample_episodes("maze", 1.0, layout_seeds=[7, 8], per_layout=10, distance=(5.0, 12.0))
    env = make_env("default", num_envs=8, episodes=eps)  # or env.set_episodes(eps)
    while not env.episodes_finished:
        obs, rewards, terminated, truncated, extras = env.step(policy(obs))
        extras["episode"]["episode_index"]  # which EpisodeSpec each ended record belongs to

``EpisodeSpec(kind, level, seed, spawn=(x, y, yaw), goal=(x, y, yaw))`` names a layout
(``"maze"``, ``"cluttered"`` or ``"empty"``) and tile-local poses; env ``i`` plays episodes
``i, i + N, ...``; envs without an episode left are idle (``env.active`` False).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from guide.config.base import override
from guide.config.env import ENV_PRESETS, EnvConfig, get_env_config
from guide.envs.episodes import EPISODE_KINDS, EpisodeSpec, sample_episodes

if TYPE_CHECKING:
    from guide.envs.nav_env import NavEnv

__all__ = [
    "ENV_PRESETS",
    "EPISODE_KINDS",
    "EnvConfig",
    "EpisodeSpec",
    "NavEnv",
    "make_env",
    "sample_episodes",
]


def make_env(
    preset: str | EnvConfig = "default",
    num_envs: int = 64,
    seed: int = 0,
    device: str = "cpu",
    episodes: Sequence[EpisodeSpec] | None = None,
    **overrides: Any,
) -> NavEnv:
    """Build a :class:`NavEnv` from a preset of :data:`ENV_PRESETS` (or an ``EnvConfig``).

    Args:
        preset: preset name (unknown names raise ConfigError listing the valid ones) or a config.
        num_envs: N parallel envs.
        seed: run seed in [0, 2**63) (terrain tiles, spawn/goal draws, randomization,
            noise); anything else raises ValueError naming ``seed``.
        device: torch device, e.g. ``"cpu"`` or ``"cuda"``.
        episodes: fixed episodes (benchmark / eval mode, curricula off); see ``EpisodeSpec``.
        **overrides: config fields by dotted path, e.g. ``**{"curriculum.terrain_levels": 4}``
            or ``episode_length_s=30.0``; unknown fields raise ConfigError.
    """
    from guide.envs.nav_env import NavEnv

    cfg = preset if isinstance(preset, EnvConfig) else get_env_config(preset)
    cfg = override(cfg, overrides)
    return NavEnv(cfg, num_envs=num_envs, seed=seed, device=device, episodes=episodes)


def __getattr__(name: str) -> Any:
    if name == "NavEnv":
        from guide.envs.nav_env import NavEnv

        return NavEnv
    raise AttributeError(f"module 'guide.envs' has no attribute {name!r}")
