"""Fixed episodes: explicit (layout, spawn, goal) lists for benchmarks and evaluation.

In fixed-episode mode (``NavEnv.set_episodes``) the env builds its world from the layouts the
episodes name, turns the curricula off, and env ``i`` plays episodes ``i, i + N, i + 2N, ...``
in order; an env with no episode left goes idle (``NavEnv.active`` False), and the run is over
when ``NavEnv.episodes_finished`` is True. Poses are tile-local ``[x, y, yaw]`` [m, m, rad].
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

#: Layout kinds an episode may name; ``"empty"`` is a walled tile without obstacles.
EPISODE_KINDS: tuple[str, ...] = ("maze", "cluttered", "empty")


@dataclasses.dataclass(frozen=True)
class EpisodeSpec:
    """One fixed episode: which tile, where the robot starts and where the goal is."""

    kind: str
    """Layout kind: ``"maze"``, ``"cluttered"`` or ``"empty"`` (border walls only)."""
    level: float
    """Layout difficulty in [0, 1] (ignored for ``"empty"``)."""
    seed: int
    """Layout seed (``generate_layout(kind, level, seed)``)."""
    spawn: tuple[float, float, float]
    """Spawn pose ``[x, y, yaw]`` in tile coordinates [m, m, rad]."""
    goal: tuple[float, float, float]
    """Goal pose ``[x, y, yaw]`` in tile coordinates [m, m, rad]."""

    def __post_init__(self) -> None:
        if self.kind not in EPISODE_KINDS:
            raise ValueError(
                f"EpisodeSpec.kind {self.kind!r} is not valid; valid kinds: {EPISODE_KINDS}"
            )
        for name in ("spawn", "goal"):
            pose = getattr(self, name)
            if len(pose) != 3 or not all(math.isfinite(float(v)) for v in pose):
                raise ValueError(f"EpisodeSpec.{name} must be 3 finite floats [x, y, yaw]")

    @property
    def layout_key(self) -> tuple[str, float, int]:
        """``(kind, level, seed)``: episodes with the same key share one tile."""
        level = 0.0 if self.kind == "empty" else float(self.level)
        return (self.kind, level, int(self.seed))


def sample_episodes(
    kind: str,
    level: float,
    layout_seeds: Sequence[int],
    per_layout: int,
    distance: tuple[float, float],
    seed: int = 0,
    terrain_cfg: object | None = None,
    clearance: float | None = None,
) -> list[EpisodeSpec]:
    """Draw ``per_layout`` spawn/goal pairs on each layout of ``layout_seeds``.

    Spawn and goal are free, ``clearance`` [m] from every obstacle (default: the env's
    ``EnvConfig().spawn_clearance``, room for the footprint to turn in place) and mutually
    reachable at a geodesic distance in ``distance = (min, max)`` [m]
    (``Layout.sample_spawn_goal``); yaws are uniform. The same arguments give the same list.
    Layouts are ordered by seed, pairs by draw.
    """
    from guide.config.env import EnvConfig
    from guide.envs.world import make_layout, with_clearance

    if clearance is None:
        clearance = EnvConfig().spawn_clearance

    rng = np.random.default_rng(np.random.SeedSequence([int(seed), len(layout_seeds), per_layout]))
    out: list[EpisodeSpec] = []
    for layout_seed in layout_seeds:
        layout = with_clearance(make_layout(kind, level, int(layout_seed), terrain_cfg), clearance)
        pairs = layout.sample_spawn_goal(rng, per_layout, distance[0], distance[1])
        yaws = rng.uniform(-math.pi, math.pi, size=(per_layout, 2))
        for k in range(per_layout):
            out.append(
                EpisodeSpec(
                    kind,
                    level,
                    int(layout_seed),
                    (float(pairs.spawn[k, 0]), float(pairs.spawn[k, 1]), float(yaws[k, 0])),
                    (float(pairs.goal[k, 0]), float(pairs.goal[k, 1]), float(yaws[k, 1])),
                )
            )
    return out
