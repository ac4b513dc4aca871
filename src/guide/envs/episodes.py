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
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import torch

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


class EpisodeSchedule:
    """The queue of a fixed-episode run: each env that starts an episode takes the next one.

    After a full reset env ``i`` plays episode ``i``; an env whose episode ends takes the next
    unplayed one, or goes idle (``active`` False, ``episode_index`` -1) when none is left.

    Args:
        episodes: the :class:`EpisodeSpec` list (at least one).
        terrain_cfg: the env's ``TerrainConfig`` (layouts are built once per distinct
            ``layout_key``, in first-seen order; ``layouts[tile_of[k]]`` is episode ``k``'s).

    Raises:
        ValueError: no episodes, an entry that is not an ``EpisodeSpec``, or a spawn / goal
            outside its tile or in an obstacle.
    """

    def __init__(self, episodes: Sequence[EpisodeSpec], terrain_cfg: Any) -> None:
        from guide.envs.world import unique_layouts

        episodes = list(episodes)
        if not episodes:
            raise ValueError("set_episodes needs at least one EpisodeSpec")
        for k, ep in enumerate(episodes):
            if not isinstance(ep, EpisodeSpec):
                raise ValueError(f"episodes[{k}] is a {type(ep).__name__}, not an EpisodeSpec")
        layouts, index = unique_layouts([ep.layout_key for ep in episodes], terrain_cfg)
        for k, ep in enumerate(episodes):
            for name in ("spawn", "goal"):
                xy = np.asarray(getattr(ep, name)[:2])
                lay = layouts[index[ep.layout_key]]
                if np.any(xy < 0) or np.any(xy >= lay.size) or lay.lookup(lay.occupancy, xy):
                    raise ValueError(
                        f"episodes[{k}].{name} {tuple(xy)} is outside the tile or in an obstacle"
                    )
        self.episodes: tuple[EpisodeSpec, ...] = tuple(episodes)
        self.layouts = layouts
        self.tile_of: list[int] = [index[ep.layout_key] for ep in episodes]
        """Tile (index into ``layouts``) of each episode."""
        self.next = 0
        """Index of the next episode to hand out."""

    def __len__(self) -> int:
        return len(self.episodes)

    def goals_xy(self) -> np.ndarray:
        """``(E, 2)`` tile-local goal positions of the episodes [m]."""
        return np.array([ep.goal[:2] for ep in self.episodes])

    def assign(self, ids: torch.Tensor, state: Any) -> None:
        """Hand the next episodes to envs ``ids (M,)``: writes ``state.episode_index``,
        ``active`` and ``tile`` in place (idle envs keep their tile and last spawn)."""
        import torch

        dev = state.tile.device
        nxt = self.next + torch.arange(ids.numel())
        have = nxt < len(self.episodes)
        self.next += int(have.sum())
        ep_idx = torch.where(have, nxt, torch.full_like(nxt, -1)).to(dev)
        state.episode_index[ids] = ep_idx
        state.active[ids] = have.to(dev)
        tiles = [
            self.tile_of[int(e)] if e >= 0 else int(state.tile[i])
            for i, e in zip(ids.tolist(), ep_idx.tolist())
        ]
        state.tile[ids] = torch.tensor(tiles, dtype=torch.long, device=dev)

    def poses(
        self, ids: torch.Tensor, state: Any
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Goal ids ``(M,)`` (the episode indices) and tile-local spawn / goal poses ``(M, 3)``
        of envs ``ids`` after :meth:`assign`; an idle env stands at its last spawn with the
        goal there."""
        import torch

        dev = state.tile.device
        spawn = state.spawn_l[ids].clone()
        goal = spawn.clone()
        goal_ids = state.goal_id[ids].clone()
        for k, e in enumerate(state.episode_index[ids].tolist()):
            if e >= 0:
                spawn[k] = torch.tensor(self.episodes[e].spawn, device=dev)
                goal[k] = torch.tensor(self.episodes[e].goal, device=dev)
                goal_ids[k] = e
        return goal_ids, spawn, goal
