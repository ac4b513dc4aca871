"""``EpisodeState``: the per-env tensors of :class:`guide.envs.nav_env.NavEnv`.

Every field is batch-first over the ``N`` envs and lives on the env's device. Frames: world
``_w``, tile-local ``_l`` (world minus the tile's corner), body ``_b``; poses ``[x, y, yaw]``
[m, m, rad]. ``NavEnv`` exposes the fields as read-only attributes (``env.tile``,
``env.base_pos_w``, ...; :class:`EpisodeStateViews`) for baselines, evaluation and plots; only
the env writes them.

Some fields alias other tensors on purpose (``tile`` is the collision map's ``env_tile``; the
base state is the locomotion step's output until a reset clones it); the helpers here keep
those semantics, so in-place writes and reassignments are not interchangeable.
"""

from __future__ import annotations

import dataclasses
import logging
from typing import Any

import torch

log = logging.getLogger(__name__)

#: Checkpoint key of the fields whose name changed when they moved here from ``NavEnv``.
_LEGACY_KEYS = {"prev_xy_l": "_prev_xy_l", "success": "_success"}
_FIELD_OF_KEY = {v: k for k, v in _LEGACY_KEYS.items()}


@dataclasses.dataclass(eq=False)
class EpisodeState:
    """Per-env state of the navigation env (see the module docstring)."""

    tile: torch.Tensor
    """(N,) long: the env's tile in the world. Shared with ``CollisionMap.env_tile``: written
    in place only."""
    goal_id: torch.Tensor
    """(N,) long: the goal's index into ``NavEnv.goals`` (fixed-episode mode: the episode's)."""
    spawn_l: torch.Tensor
    """(N, 3): spawn pose, tile-local [m, m, rad]."""
    goal_l: torch.Tensor
    """(N, 3): goal pose, tile-local [m, m, rad]."""
    goal0: torch.Tensor
    """(N, 3): the goal in the spawn's body frame [m, m, rad]; constant per episode."""
    cmd: torch.Tensor
    """(N, 3): the filtered command ``a_{t-1}`` [vx m/s, vy m/s, wz rad/s], body frame."""
    a_max: torch.Tensor
    """(N, 3): the command filter's magnitude clip [m/s, m/s, rad/s]."""
    da_max: torch.Tensor
    """(N, 3): the command filter's change limit per policy step [m/s, m/s, rad/s]."""
    episode_steps: torch.Tensor
    """(N,) long: policy steps (0.1 s) since the episode started."""
    time_limit: torch.Tensor
    """(N,) long: the episode is truncated once ``episode_steps`` reaches it [steps]."""
    hold_steps: torch.Tensor
    """(N,) long: consecutive steps within the goal tolerance [steps]."""
    d_euc0: torch.Tensor
    """(N,): Euclidean distance spawn -> goal [m]."""
    d_euc_best: torch.Tensor
    """(N,): smallest Euclidean distance to the goal this episode, before this step [m]."""
    d_euc: torch.Tensor
    """(N,): Euclidean distance base -> goal now [m]."""
    d_cell0: torch.Tensor
    """(N,): cell (maze hops / geodesic) distance spawn -> goal [m]."""
    d_cell_best: torch.Tensor
    """(N,): smallest cell distance to the goal this episode [m]."""
    d_cell: torch.Tensor
    """(N,): cell distance base -> goal now (held while the base is inside a wall) [m]."""
    explored: torch.Tensor
    """(N, Hm, Wm) float 0/1: cells of the critic-map grid (0.2 m) visited this episode."""
    active: torch.Tensor
    """(N,) bool: fixed-episode mode: the env plays an episode (False: idle). Always True in
    curriculum mode."""
    episode_index: torch.Tensor
    """(N,) long: fixed-episode mode: the index of the episode being played (-1: none)."""
    path_length: torch.Tensor
    """(N,): distance the base travelled this episode (tile-local xy, per step) [m]."""
    min_distance: torch.Tensor
    """(N,): smallest Euclidean distance to the goal this episode, this step included [m]."""
    any_collision: torch.Tensor
    """(N,) bool: the body touched an obstacle this episode."""
    prev_xy_l: torch.Tensor
    """(N, 2): base position at the previous step, tile-local [m]."""
    base_pos_w: torch.Tensor
    """(N, 3): base position, world [m]."""
    base_rot_w: torch.Tensor
    """(N, 3, 3): base orientation, body -> world."""
    base_yaw: torch.Tensor
    """(N,): base yaw, world [rad]."""
    lin_vel_b: torch.Tensor
    """(N, 3): base linear velocity, body frame [m/s]."""
    foot_contacts: torch.Tensor
    """(N, 4) bool: foot contacts (FL, FR, HL, HR)."""
    reachable: torch.Tensor
    """(N,) bool: ``I_reach``: the goal is nearer than ``sigma_soft`` and in line of sight."""
    success: torch.Tensor
    """(N,) bool: success (held within the tolerance, not fallen) at the last step."""
    reached: torch.Tensor
    """(N,) bool: success was seen this episode."""
    arrival_steps: torch.Tensor
    """(N,) long: the step of the first success this episode [steps] (0 before)."""
    last_collided: torch.Tensor
    """(N,) bool: the body touched an obstacle during the last step."""
    returns: dict[str, torch.Tensor]
    """{reward group: (N,)}: the summed rewards of this episode."""

    @classmethod
    def allocate(
        cls,
        n: int,
        device: torch.device,
        map_shape: tuple[int, ...],
        a_max: torch.Tensor,
        da_max: torch.Tensor,
        max_steps: int,
        groups: tuple[str, ...],
    ) -> EpisodeState:
        """Initial state of ``n`` envs: zeros, standing at the world origin, every env active,
        no episode; ``a_max`` / ``da_max`` (n, 3) as drawn by the env, the time limit
        ``max_steps``; ``map_shape`` ``(Hm, Wm)`` of ``explored``."""

        def zeros(*shape: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
            return torch.zeros(shape, dtype=dtype, device=device)

        long, bool_ = torch.long, torch.bool
        return cls(
            tile=zeros(n, dtype=long),
            goal_id=zeros(n, dtype=long),
            spawn_l=zeros(n, 3),
            goal_l=zeros(n, 3),
            goal0=zeros(n, 3),
            cmd=zeros(n, 3),
            a_max=a_max,
            da_max=da_max,
            episode_steps=zeros(n, dtype=long),
            time_limit=torch.full((n,), max_steps, dtype=long, device=device),
            hold_steps=zeros(n, dtype=long),
            d_euc0=zeros(n),
            d_euc_best=zeros(n),
            d_euc=zeros(n),
            d_cell0=zeros(n),
            d_cell_best=zeros(n),
            d_cell=zeros(n),
            explored=zeros(n, *map_shape),
            active=torch.ones(n, dtype=bool_, device=device),
            episode_index=torch.full((n,), -1, dtype=long, device=device),
            path_length=zeros(n),
            min_distance=zeros(n),
            any_collision=zeros(n, dtype=bool_),
            prev_xy_l=zeros(n, 2),
            base_pos_w=zeros(n, 3),
            base_rot_w=torch.eye(3, device=device).repeat(n, 1, 1),
            base_yaw=zeros(n),
            lin_vel_b=zeros(n, 3),
            foot_contacts=torch.ones((n, 4), dtype=bool_, device=device),
            reachable=zeros(n, dtype=bool_),
            success=zeros(n, dtype=bool_),
            reached=zeros(n, dtype=bool_),
            arrival_steps=zeros(n, dtype=long),
            last_collided=zeros(n, dtype=bool_),
            returns={g: zeros(n) for g in groups},
        )

    # ------------------------------------------------------------------ episodes
    def start(
        self,
        ids: torch.Tensor,
        goal_id: torch.Tensor,
        spawn: torch.Tensor,
        goal: torch.Tensor,
        goal0: torch.Tensor,
        d_euc: torch.Tensor,
        d_cell: torch.Tensor,
        time_limit: int,
    ) -> None:
        """Begin new episodes in envs ``ids (M,)``: goal ``goal_id (M,)``, tile-local ``spawn``
        / ``goal`` poses ``(M, 3)``, ``goal0 (M, 3)``, initial distances ``(M,)`` [m]; the
        counters, metrics and the command restart (in place)."""
        self.goal_id[ids] = goal_id
        self.spawn_l[ids], self.goal_l[ids] = spawn, goal
        self.goal0[ids] = goal0
        self.d_euc0[ids] = self.d_euc_best[ids] = self.d_euc[ids] = d_euc
        self.d_cell0[ids] = self.d_cell_best[ids] = self.d_cell[ids] = d_cell
        self.min_distance[ids] = d_euc
        self.cmd[ids] = 0.0
        self.episode_steps[ids] = 0
        self.time_limit[ids] = time_limit
        self.hold_steps[ids] = 0
        self.path_length[ids] = 0.0
        self.any_collision[ids] = False
        self.last_collided[ids] = False
        self.reached[ids] = False
        self.arrival_steps[ids] = 0
        for ret in self.returns.values():
            ret[ids] = 0.0
        self.prev_xy_l[ids] = spawn[:, :2]

    def set_base(self, ls: Any) -> None:
        """Take the base state of a ``LocomotionStep`` (the tensors themselves, not copies)."""
        self.base_pos_w = ls.base_pos_w
        self.base_rot_w = ls.base_rot_w
        self.base_yaw = ls.yaw
        self.lin_vel_b = ls.lin_vel_b
        self.foot_contacts = ls.contacts.bool()

    def place_at_spawn(self, ids: torch.Tensor, xy_w: torch.Tensor, height: float) -> None:
        """Stand envs ``ids (M,)`` still at their spawn: world ``xy_w (M, 2)`` [m], base
        ``height`` [m], the spawn yaw. The base tensors are cloned first (they may be the
        locomotion backend's own)."""
        if ids.numel() == 0:
            return
        for name in ("base_pos_w", "base_rot_w", "base_yaw", "lin_vel_b", "foot_contacts"):
            setattr(self, name, getattr(self, name).clone())
        spawn = self.spawn_l[ids]
        z = torch.full_like(xy_w[:, :1], height)
        self.base_pos_w[ids] = torch.cat([xy_w, z], dim=-1)
        c, s = torch.cos(spawn[:, 2]), torch.sin(spawn[:, 2])
        rot = torch.zeros((ids.numel(), 3, 3), device=xy_w.device)
        rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1], rot[:, 2, 2] = c, -s, s, c, 1.0
        self.base_rot_w[ids] = rot
        self.base_yaw[ids] = spawn[:, 2]
        self.lin_vel_b[ids] = 0.0
        self.foot_contacts[ids] = True

    # ------------------------------------------------------------------ checkpoints
    def tensors(self) -> dict[str, torch.Tensor]:
        """Clones of the tensor fields (``returns`` excepted) under their checkpoint keys."""
        return {
            _LEGACY_KEYS.get(f.name, f.name): getattr(self, f.name).clone()
            for f in dataclasses.fields(self)
            if f.name != "returns"
        }

    def load_tensors(self, tensors: dict[str, torch.Tensor], device: torch.device) -> None:
        """Restore :meth:`tensors` output; ``tile`` is copied in place (it is shared)."""
        names = {f.name for f in dataclasses.fields(self)} - {"returns"}
        ignored = []
        for key, value in tensors.items():
            name = _FIELD_OF_KEY.get(key, key)
            if name == "tile":
                self.tile.copy_(value)
            elif name in names:
                setattr(self, name, value.to(device).clone())
            else:
                ignored.append(key)
        if ignored:
            log.warning("env state: ignored unknown tensors %s", ignored)


class _View:
    """Read-only attribute of the env reading the same-named field of its ``state``."""

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, env: Any, owner: type | None = None) -> Any:
        return self if env is None else getattr(env.state, self.name)

    def __set__(self, env: Any, value: Any) -> None:
        raise AttributeError(f"{self.name} is read-only; the env writes its state.{self.name}")


class EpisodeStateViews:
    """Mixin: the public :class:`EpisodeState` fields as read-only attributes of an object
    with a ``state`` (the env), e.g. ``env.base_pos_w is env.state.base_pos_w``."""

    state: EpisodeState
    tile = _View()
    goal_id = _View()
    spawn_l = _View()
    goal_l = _View()
    goal0 = _View()
    cmd = _View()
    a_max = _View()
    da_max = _View()
    episode_steps = _View()
    time_limit = _View()
    hold_steps = _View()
    d_euc0 = _View()
    d_euc_best = _View()
    d_euc = _View()
    d_cell0 = _View()
    d_cell_best = _View()
    d_cell = _View()
    explored = _View()
    active = _View()
    episode_index = _View()
    path_length = _View()
    min_distance = _View()
    any_collision = _View()
    base_pos_w = _View()
    base_rot_w = _View()
    base_yaw = _View()
    lin_vel_b = _View()
    foot_contacts = _View()
    reachable = _View()
    reached = _View()
    arrival_steps = _View()
    last_collided = _View()
    returns = _View()


def tensor_state(obj: Any) -> dict[str, Any]:
    """Public tensor attributes of ``obj`` (and tensor fields of its dataclass attributes),
    cloned: the state of a backend without a ``state_dict`` of its own. Private (``_``)
    attributes are taken to be constants derived from the config and seed (e.g. noise tables)."""
    if hasattr(obj, "state_dict"):
        return {"__state_dict__": obj.state_dict()}
    out: dict[str, Any] = {}
    for name, value in vars(obj).items():
        if name.startswith("_"):
            continue
        if isinstance(value, torch.Tensor):
            out[name] = value.clone()
        elif dataclasses.is_dataclass(value) and not isinstance(value, type):
            for f in dataclasses.fields(value):
                v = getattr(value, f.name)
                if isinstance(v, torch.Tensor):
                    out[f"{name}.{f.name}"] = v.clone()
    return out


def load_tensor_state(obj: Any, state: dict[str, Any]) -> None:
    """Inverse of :func:`tensor_state` (copies in place where shapes match)."""
    if "__state_dict__" in state:
        obj.load_state_dict(state["__state_dict__"])
        return
    for key, value in state.items():
        owner, _, name = key.rpartition(".")
        target = getattr(obj, owner) if owner else obj
        if target is None:  # a dataclass attribute that is unset here (e.g. a cached plan)
            continue
        current = getattr(target, name)
        if isinstance(current, torch.Tensor) and current.shape == value.shape:
            current.copy_(value)
        else:
            setattr(target, name, value.to(current.device).clone())
