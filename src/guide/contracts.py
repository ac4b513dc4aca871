"""The names, shapes and interfaces the parts of guide agree on (``docs/architecture.md``).

Every other module imports these; nobody redefines them:

- the observation table :data:`OBSERVATIONS` (key, reader, shape without the batch dim, units)
  and :func:`observation_shapes` (the numbers for an ``EnvConfig``); the key groups derived
  from it: :data:`ACTOR_KEYS` (the ONNX graph's input order), :data:`CRITIC_KEYS`,
  :data:`HISTORY_KEYS`, :data:`ESTIMATOR_INPUTS`;
- the anchors: :data:`ANCHOR_KEYS` (head name -> observation key of its ground truth),
  :data:`ANCHOR_NAMES` (graph output order), :data:`TARGET_KEYS`, :data:`ORACLE_KEYS`;
- the 46-dim proprio frame (:data:`PROPRIO_FIELDS`, :data:`PROPRIO_SLICES`,
  :data:`PROPRIO_DIM`) and the privileged critic vector (:data:`CRITIC_VEC_FIELDS`,
  :data:`CRITIC_VEC_SLICES`, :data:`CRITIC_VEC_DIM`); the twist (:data:`ACTION_NAMES`);
- the interfaces: :class:`LocomotionBackend` (with :class:`LocomotionStep`), :class:`VecEnv`
  and :class:`EpisodeEnv` (what trainers and the evaluator call on an env),
  :class:`ActorCritic` (what they call on a model).

Batch-first tensors, ``N`` envs (``B`` in a model), rollouts ``(T, N, ...)``; suffix ``_b`` body
frame (x forward, y left, z up), ``_w`` world; SI units. This module imports neither torch nor
any other part of guide (``guide.config`` only when :func:`observation_shapes` is called
without a config), so the torch-free deploy runtime reads it too.
"""

from __future__ import annotations

import dataclasses
import operator
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

if TYPE_CHECKING:
    import torch

    from guide.config.env import EnvConfig

__all__ = [
    "ACTION_DIM",
    "ACTION_NAMES",
    "ACTION_UNITS",
    "ACTOR_KEYS",
    "ANCHOR_KEYS",
    "ANCHOR_NAMES",
    "CRITIC_KEYS",
    "CRITIC_VEC_DIM",
    "CRITIC_VEC_FIELDS",
    "CRITIC_VEC_SLICES",
    "ESTIMATOR_INPUTS",
    "HISTORY_KEYS",
    "OBSERVATIONS",
    "OBS_KEYS",
    "ORACLE_KEYS",
    "PROPRIO_DIM",
    "PROPRIO_FIELDS",
    "PROPRIO_SLICES",
    "TARGET_KEYS",
    "ActResult",
    "ActorCritic",
    "EpisodeEnv",
    "EvalResult",
    "LocomotionBackend",
    "LocomotionStep",
    "Observation",
    "VecEnv",
    "observation_shapes",
]

# --------------------------------------------------------------------------- proprio frame
PROPRIO_FIELDS: tuple[tuple[str, int], ...] = (
    ("t_ep", 1),
    ("a_prev", 3),
    ("ang_vel_b", 3),
    ("gravity_b", 3),
    ("q", 12),
    ("dq", 12),
    ("q_target_prev", 12),
)
"""(name, width) of each block of a proprio frame, in order (paper Appendix A): episode time
[s]; executed command [vx, vy, wz] (m/s, m/s, rad/s); IMU angular velocity, body frame
[rad/s]; projected gravity, body frame (unit vector); joint positions [rad]; joint velocities
[rad/s]; joint position targets of the previous low-level control step [rad]. Joint order
FL, FR, HL, HR x (HipX, HipY, Knee) (``guide.robot.lite3.JOINT_NAMES``)."""


def _offsets(fields: Sequence[tuple[str, int]]) -> dict[str, tuple[int, int]]:
    """name -> (start, stop) of consecutive blocks of the given widths."""
    out, start = {}, 0
    for name, width in fields:
        out[name] = (start, start + width)
        start += width
    return out


PROPRIO_SLICES: dict[str, slice] = {n: slice(*ab) for n, ab in _offsets(PROPRIO_FIELDS).items()}
"""Name -> slice into a 46-dim frame: t_ep 0:1, a_prev 1:4, ang_vel_b 4:7, gravity_b 7:10,
q 10:22, dq 22:34, q_target_prev 34:46."""
PROPRIO_DIM: int = sum(width for _, width in PROPRIO_FIELDS)
"""Width of a proprio frame (46)."""

# --------------------------------------------------------------------------- critic vector
CRITIC_VEC_FIELDS: tuple[tuple[str, int], ...] = (
    ("p_t", PROPRIO_DIM),
    ("lin_vel_b", 3),
    ("reachable", 1),
    ("goal_b", 3),
    ("spawn_b", 3),
    ("a_max", 3),
    ("da_max", 3),
    ("contacts", 4),
)
"""(name, width) of each block of ``critic_vec`` (paper Appendix C), in order: the newest
proprio frame; true body velocity [m/s]; goal in line of sight (0/1); goal and spawn
``[x, y, yaw]`` in the body frame (m, m, rad); the env's command limits ``a_max`` and
``da_max`` (m/s, m/s, rad/s); foot contacts FL, FR, HL, HR (0/1)."""
CRITIC_VEC_SLICES: dict[str, tuple[int, int]] = _offsets(CRITIC_VEC_FIELDS)
"""Name -> (start, stop) into ``critic_vec``: p_t 0:46, lin_vel_b 46:49, reachable 49:50,
goal_b 50:53, spawn_b 53:56, a_max 56:59, da_max 59:62, contacts 62:66."""
CRITIC_VEC_DIM: int = sum(width for _, width in CRITIC_VEC_FIELDS)
"""Width of ``critic_vec`` (66)."""

# --------------------------------------------------------------------------- action
ACTION_NAMES: tuple[str, ...] = ("vx", "vy", "wz")
"""Components of a twist (raw policy action and filtered command), body frame."""
ACTION_UNITS: tuple[str, ...] = ("m/s", "m/s", "rad/s")
"""Units of :data:`ACTION_NAMES`."""
ACTION_DIM: int = len(ACTION_NAMES)
"""Width of an action (3)."""


# --------------------------------------------------------------------------- observations
@dataclasses.dataclass(frozen=True)
class Observation:
    """One entry of the observation table."""

    key: str
    """Key in the env's observation dict."""
    reader: str
    """``"actor"`` (what a robot has: the policy's inputs), ``"critic"`` (privileged, the value
    networks only) or ``"target"`` (privileged ground truth of an anchor)."""
    shape: tuple[int | str, ...]
    """Shape without the batch dim; a string is a (dotted) ``EnvConfig`` attribute."""
    units: str
    """Meaning, frame and units."""


OBSERVATIONS: tuple[Observation, ...] = (
    Observation("prop_low", "actor", ("prop_low_frames", PROPRIO_DIM),
                "proprio frames at 10 Hz (one per policy step), oldest first; PROPRIO_FIELDS"),
    Observation("prop_high", "actor", ("prop_high_frames", PROPRIO_DIM),
                "proprio frames at 200 Hz of the last policy step, oldest first; "
                "prop_high[:, -1] == prop_low[:, -1]"),
    Observation("depth", "actor", ("depth_frames", "camera.out_height", "camera.out_width"),
                "preprocessed depth frames at 10 Hz, oldest first; near..far m -> [-0.5, 0.5]"),
    Observation("goal0", "actor", (3,),
                "target [x m, y m, yaw rad] in the spawn body frame, given once per episode"),
    Observation("critic_vec", "critic", (CRITIC_VEC_DIM,), "privileged vector; CRITIC_VEC_FIELDS"),
    Observation("critic_maps", "critic", (2, "terrain.critic_map_size", "terrain.critic_map_size"),
                "tile occupancy fraction [0, 1] and explored region (0/1); rows = y, cols = x"),
    Observation("vel_b", "target", (3,), "true base linear velocity, body frame [m/s]"),
    Observation("goal_b", "target", (3,), "target [x m, y m, yaw rad] in the current body frame"),
    Observation("spawn_b", "target", (3,), "spawn [x m, y m, yaw rad] in the current body frame"),
)  # fmt: skip
"""The env's observations, in ``obs_shapes`` order. On reset the histories
(:data:`HISTORY_KEYS`) are filled with the first frame repeated."""

OBS_KEYS: tuple[str, ...] = tuple(o.key for o in OBSERVATIONS)
"""Every observation key, table order."""
ACTOR_KEYS: tuple[str, ...] = tuple(o.key for o in OBSERVATIONS if o.reader == "actor")
"""The actor's observation inputs in call order: ``prop_low, prop_high, depth, goal0`` (the
exported ONNX graph takes them first, in this order; deployed graphs depend on it)."""
CRITIC_KEYS: tuple[str, ...] = tuple(o.key for o in OBSERVATIONS if o.reader == "critic")
"""The value networks' inputs: ``critic_vec, critic_maps``."""
HISTORY_KEYS: tuple[str, ...] = ("prop_low", "prop_high", "depth")
"""Actor inputs that are histories (leading dim = frames, oldest first)."""
ESTIMATOR_INPUTS: tuple[str, ...] = ("prop_low", "prop_high", "goal0")
"""What the spatial-anchor estimator reads (proprio and ``goal0``; no depth)."""

ANCHOR_KEYS: dict[str, str] = {"vel": "vel_b", "goal": "goal_b", "spawn": "spawn_b"}
"""Anchor head name -> observation key of its ground truth (the estimation loss's target)."""
ANCHOR_NAMES: tuple[str, ...] = tuple(ANCHOR_KEYS)
"""Anchors a variant may predict, in graph output order: ``vel`` (B, 3) body velocity [m/s],
``goal`` / ``spawn`` (B, 3) ``[x, y, yaw]`` in the current body frame (m, m, rad)."""
TARGET_KEYS: tuple[str, ...] = tuple(ANCHOR_KEYS.values())
"""Ground-truth observations of the anchors: ``vel_b, goal_b, spawn_b``."""
ORACLE_KEYS: tuple[str, ...] = (ANCHOR_KEYS["goal"], ANCHOR_KEYS["spawn"])
"""Ground truth the ``gt-train`` oracle reads as actor input (a robot does not have it)."""


def observation_shapes(env_cfg: EnvConfig | None = None) -> dict[str, tuple[int, ...]]:
    """``{key: shape without the batch dim}`` of :data:`OBSERVATIONS` for ``env_cfg`` (default
    ``EnvConfig()``): ``prop_low (10, 46)``, ``prop_high (20, 46)``, ``depth (8, 30, 43)``,
    ``goal0 (3,)``, ``critic_vec (66,)``, ``critic_maps (2, 60, 60)``, ``vel_b``, ``goal_b``,
    ``spawn_b`` ``(3,)`` each with the default config."""
    if env_cfg is None:
        from guide.config.env import EnvConfig

        env_cfg = EnvConfig()
    return {o.key: _resolve(o.shape, env_cfg) for o in OBSERVATIONS}


def _resolve(shape: tuple[int | str, ...], cfg: Any) -> tuple[int, ...]:
    return tuple(int(operator.attrgetter(d)(cfg)) if isinstance(d, str) else d for d in shape)


# --------------------------------------------------------------------------- locomotion
@dataclasses.dataclass
class LocomotionStep:
    """What one policy step of a backend returns. ``N`` envs, ``S`` = 20 sub-steps.

    All tensors live on the backend's device; world quantities are privileged (critic, rewards,
    rendering), ``frames`` is the only thing an actor may see.
    """

    frames: torch.Tensor
    """``(N, S, 46)`` proprio frames at 200 Hz in :data:`PROPRIO_SLICES` order (sensor noise
    included); ``frames[:, -1]`` is the newest."""
    base_pos_w: torch.Tensor
    """``(N, 3)`` base position in the world at the end of the step [m]."""
    base_rot_w: torch.Tensor
    """``(N, 3, 3)`` base orientation, body -> world rotation matrix."""
    yaw: torch.Tensor
    """``(N,)`` heading [rad], counter-clockwise from world +x, wrapped to (-pi, pi]."""
    lin_vel_b: torch.Tensor
    """``(N, 3)`` true base linear velocity in the body frame [m/s]."""
    ang_vel_b: torch.Tensor
    """``(N, 3)`` true base angular velocity in the body frame [rad/s] (no sensor noise)."""
    contacts: torch.Tensor
    """``(N, 4)`` bool foot contacts (FL, FR, HL, HR) at the end of the step."""
    torques: torch.Tensor
    """``(N, 12)`` joint torques at the end of the step [N m]."""
    joint_acc: torch.Tensor
    """``(N, 12)`` joint accelerations at the end of the step [rad/s^2]."""
    collided: torch.Tensor
    """``(N,)`` bool: the body footprint touched an obstacle during any sub-step."""
    fell: torch.Tensor
    """``(N,)`` bool: a fall (hard impact) happened this step; a bad termination."""


@runtime_checkable
class LocomotionBackend(Protocol):
    """A batched low-level locomotion model: commands in, 200 Hz proprioception out.

    Constructed as ``Backend(cfg, num_envs, device, seed, collision)``; ``collision`` is a
    ``guide.robot.collision.CollisionMap`` or ``None`` (open floor).
    """

    num_envs: int
    device: torch.device
    dt: float
    """Sub-step [s] (0.005)."""
    substeps: int
    """Sub-steps per policy step (20)."""
    episode_keyed: bool
    """Whether ``reset`` takes ``episode_keys (M,) int64``: each episode's randomness keyed by
    it (``guide.streams``), so a fixed episode plays the same in any env slot and batch;
    False: the backend's own per-env streams."""

    def reset(self, env_ids: torch.Tensor, pose_w: torch.Tensor, **kw) -> None:
        """Place envs ``env_ids (M,) long`` standing still at ``pose_w (M, 3) = [x, y, yaw]``
        (world, m and rad) in the default pose and draw their per-episode randomization
        (``episode_keys=`` where ``episode_keyed``)."""
        ...

    def step(self, cmd: torch.Tensor, t_ep: torch.Tensor) -> LocomotionStep:
        """Advance every env by one policy step under the filtered command ``cmd (N, 3)``
        = body-frame ``[vx, vy, wz]`` (m/s, m/s, rad/s); ``t_ep (N,)`` is the episode time [s]
        at the start of the step (frame ``j`` carries ``t_ep + (j + 1) * dt``)."""
        ...

    def observe(self, t_ep: torch.Tensor) -> torch.Tensor:
        """``(N, 46)`` proprio frame of the current state (what the env repeats to fill its
        histories on reset), with episode time ``t_ep (N,)`` [s]."""
        ...


# --------------------------------------------------------------------------- env
@runtime_checkable
class VecEnv(Protocol):
    """What the trainers (``guide.rl``) call on an env: ``N = num_envs`` envs stepped at once.

    An env with ``state_dict() -> dict`` / ``load_state_dict(dict)`` (tensors only) resumes
    bit-for-bit from a checkpoint; one without restarts from :meth:`reset`.
    """

    num_envs: int
    device: torch.device
    obs_shapes: dict[str, tuple[int, ...]]
    """Observation key -> shape without ``N`` (:func:`observation_shapes` for a ``NavEnv``)."""
    reward_groups: tuple[str, ...]
    """Names of the reward groups, one critic each (``("sparse", "dense")``)."""

    def reset(self) -> dict[str, torch.Tensor]:
        """Start a new episode in every env; the first observations ``{key: (N, ...)}``."""
        ...

    def step(
        self, action: torch.Tensor
    ) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor], torch.Tensor, torch.Tensor, dict]:
        """Advance one policy step under the raw twist ``action (N, 3)`` [vx, vy, wz] (m/s,
        m/s, rad/s). Returns ``(obs, rewards {group: (N,)}, terminated (N,) bool, truncated
        (N,) bool, extras)``; ``extras`` holds ``terms`` {name: (N,)}, ``time_outs`` (N,),
        ``episode`` {metric: (M,)} of the M episodes that ended and ``log`` {name: float} (a
        mapping, possibly computed when read: a trainer reads it once per rollout). Finished
        envs are reset inside; ``obs`` is then their new episode's first."""
        ...


@runtime_checkable
class EpisodeEnv(VecEnv, Protocol):
    """A :class:`VecEnv` with the fixed-episode mode the evaluator (``guide.eval``) drives.

    ``NavEnv`` is one; its privileged state (poses, tiles, the world) is read by baselines
    and plots as documented there, outside this protocol.
    """

    step_dt: float
    """Policy step [s] (0.1)."""
    max_episode_steps: int
    """Episode time limit [policy steps] (600)."""
    active: torch.Tensor
    """``(N,)`` bool: the env still has an episode to play (idle envs step silently)."""
    episode_index: torch.Tensor
    """``(N,)`` long: index of the episode each env plays (-1 before any)."""

    @property
    def fixed_episodes(self) -> bool:
        """True when the env plays a fixed episode list (curricula off)."""
        ...

    @property
    def num_fixed_episodes(self) -> int:
        """Length of that list."""
        ...

    @property
    def episodes_finished(self) -> bool:
        """Every fixed episode has been played to its end."""
        ...

    def observations(self) -> dict[str, torch.Tensor]:
        """The latest observations (what the last ``reset`` / ``step`` returned)."""
        ...

    def set_episodes(self, episodes: Sequence[Any]) -> dict[str, torch.Tensor]:
        """Switch to the fixed ``EpisodeSpec`` list ``episodes`` and reset; the first obs."""
        ...


# --------------------------------------------------------------------------- actor-critic
@runtime_checkable
class ActResult(Protocol):
    """What ``ActorCritic.act`` returns for one step of ``B`` envs."""

    action: torch.Tensor
    """``(B, 3)`` sampled (deterministic: mean) raw twist."""
    log_prob: torch.Tensor
    """``(B,)`` log-density of ``action``."""
    mean: torch.Tensor
    """``(B, 3)`` mean twist."""
    anchors: dict[str, torch.Tensor]
    """Predicted anchors of the enabled heads (:data:`ANCHOR_NAMES`), ``(B, 3)`` each."""
    state: dict[str, torch.Tensor]
    """Recurrent state after the step."""


@runtime_checkable
class EvalResult(Protocol):
    """What ``ActorCritic.evaluate`` returns for a replayed ``(T, B)`` sequence."""

    mean: torch.Tensor
    """``(T, B, 3)`` mean twist."""
    log_std: torch.Tensor
    """``(3,)`` (or broadcastable) log standard deviation."""
    log_prob: torch.Tensor
    """``(T, B)`` log-density of the given actions (PPO also accepts a method
    ``log_prob(actions)``)."""
    entropy: torch.Tensor
    """``(T, B)`` entropy of the action distribution [nats]."""
    anchors: dict[str, torch.Tensor]
    """Predicted anchors, ``(T, B, 3)`` each."""
    values: torch.Tensor | None
    """``(T, B, G)`` value per critic; None when ``values=False``."""


@runtime_checkable
class ActorCritic(Protocol):
    """The recurrent actor-critic API trainers, evaluator and export call
    (``guide.networks.GuideActorCritic``; also a ``torch.nn.Module``).

    A model declares what the trainer may rely on (no probing): ``samples_with_generator``
    (``act`` samples from the ``generator`` it is given, else from torch's global RNG) and
    ``has_depth_cache`` (``refresh_depth_cache`` is called before each rollout). The state
    methods return the new state. ``estimation_loss`` may return ``(loss, info)``.
    """

    samples_with_generator: bool
    """``act`` draws from its ``generator`` argument (exact resume with a seeded generator)."""
    has_depth_cache: bool
    """The recurrent state caches depth features; PPO refreshes them before each rollout."""

    variant: str
    """Name in ``guide.config.networks.VARIANTS``."""
    anchor_names: tuple[str, ...]
    """Enabled anchor heads, a subsequence of :data:`ANCHOR_NAMES`."""
    value_names: tuple[str, ...]
    """Column names of every value tensor (the reward groups, or ``("total",)``)."""
    log_std: torch.Tensor
    """``(3,)`` state-independent log standard deviation of the action Gaussian."""
    critic: torch.nn.Module
    """The value networks (PPO may clip their gradients apart; DAgger leaves them alone)."""

    @property
    def state_keys(self) -> tuple[str, ...]:
        """Names of the recurrent state tensors, ``initial_state`` order."""
        ...

    def initial_state(self, batch: int, device: torch.device | str) -> dict[str, torch.Tensor]:
        """Zero recurrent state for ``batch`` envs, marked fresh."""
        ...

    def reset_state(
        self, state: Mapping[str, torch.Tensor], done: torch.Tensor
    ) -> dict[str, torch.Tensor]:
        """The state with the ``done (B,)`` envs reset."""
        ...

    def detach_state(self, state: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """The state cut from the autograd graph."""
        ...

    def refresh_depth_cache(
        self, state: Mapping[str, torch.Tensor], depth: torch.Tensor
    ) -> dict[str, torch.Tensor]:
        """The state with cached depth features re-encoded from ``depth (B, 8, H, W)`` by the
        current weights (before each rollout)."""
        ...

    def act(
        self,
        obs: Mapping[str, torch.Tensor],
        state: Mapping[str, torch.Tensor],
        deterministic: bool = False,
        generator: torch.Generator | None = None,
    ) -> ActResult:
        """One policy step from the :data:`ACTOR_KEYS` of ``obs`` (``(B, ...)`` each)."""
        ...

    def value(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """``(B, G)`` values from the :data:`CRITIC_KEYS` of ``obs``."""
        ...

    def evaluate(
        self,
        obs_seq: Mapping[str, torch.Tensor],
        state0: Mapping[str, torch.Tensor],
        done_prev: torch.Tensor,
        actions: torch.Tensor,
        values: bool = True,
    ) -> EvalResult:
        """Replay ``(T, B)`` sequences from ``state0``; ``done_prev (T, B)`` bool marks the
        steps that start an episode, ``actions (T, B, 3)`` the actions taken."""
        ...

    def estimation_loss(
        self, anchors: Mapping[str, torch.Tensor], obs: Mapping[str, torch.Tensor]
    ) -> torch.Tensor:
        """Scalar anchor loss of ``anchors`` against the :data:`ANCHOR_KEYS` targets of
        ``obs``."""
        ...

    def estimation_terms(
        self, anchors: Mapping[str, torch.Tensor], obs: Mapping[str, torch.Tensor]
    ) -> dict[str, torch.Tensor]:
        """Per-head scalar losses of :meth:`estimation_loss`."""
        ...

    def estimator_state(self, batch: int, device: torch.device | str) -> dict[str, torch.Tensor]:
        """Initial state of :meth:`estimate_sequence`."""
        ...

    def estimate_sequence(
        self,
        obs_seq: Mapping[str, torch.Tensor],
        state: Mapping[str, torch.Tensor],
        done_prev: torch.Tensor,
    ) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
        """The estimator alone over ``(T, B)`` from :data:`ESTIMATOR_INPUTS`: ``(anchors, state)``."""
        ...

    def export_actor(self) -> torch.nn.Module:
        """A deterministic ONNX-exportable actor: inputs :data:`ACTOR_KEYS`, then the state."""
        ...
