"""The GUIDE actor-critic: multi-frequency proprio encoder, spatial anchors, depth fusion, critics.

Data flow of one policy step (10 Hz), batch-first, ``B`` envs:

- proprio: ``prop_high (B, 20, 46)`` (200 Hz; 5 frames at 50 Hz in ``no-high-freq``) -> frame
  MLP + positions -> self-attention -> last token ``z_h (B, Dp)``; ``[prop_low (B, 10, 46),
  goal0 (B, 3)]`` -> frame MLP -> 10 tokens; ``[low tokens, z_h]`` -> joint self-attention ->
  last token -> GRU -> ``z_p (B, Hp)``.
- anchors: three MLP heads on ``z_p`` -> ``vel (B, 3)`` [m/s, body], ``goal (B, 3)`` and
  ``spawn (B, 3)`` ([x, y, yaw] in the current body frame, m / rad).
- depth: a shared CNN encodes each 30x43 frame ONCE into ``(B, Dd)``; the last 8 frame features
  live in the recurrent state (``depth_feat``) -> temporal self-attention -> ``z_d (B, 8, Dd)``;
  cross-attention with ``z_p`` as the query -> GRU -> ``z_s (B, Hs)``.
- actor: MLP on ``[z_s, v, g, s (those enabled), prop_low[:, -1]]`` -> mean twist ``[vx, vy,
  wz]`` (m/s, m/s, rad/s); Gaussian with a learned state-independent ``log_std (3,)``.
- critics: per reward group, an MLP on [MLP(critic_vec), CNN(critic_maps)]; the ``G`` critics
  are computed at once with grouped convolutions / batched matmuls, but share no weights.

Recurrent state (a dict of tensors, batch-first): ``h_prop (B, Hp)``, ``h_spatial (B, Hs)``,
``depth_feat (B, 8, Dd)``, ``fresh (B,)`` float (1 = the episode just (re)started: the next
``act`` fills the depth cache with the new first frame's features repeated).
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Mapping
from typing import ClassVar

import torch
import torch.nn.functional as F
from torch import nn

from guide.config.base import ConfigError
from guide.config.networks import NetworkConfig, VariantSpec, get_variant
from guide.contracts import (
    ACTION_DIM,
    ACTOR_KEYS,
    ANCHOR_KEYS,
    CRITIC_KEYS,
    ESTIMATOR_INPUTS,
    ORACLE_KEYS,
)
from guide.networks import odometry
from guide.networks.layers import AttentionBlock, CrossAttention, GroupedLinear, GroupedMLP, mlp
from guide.networks.scaling import InputScaling
from guide.networks.sequence import (
    FragmentLayout,
    depth_window_index,
    fragment_layout,
    gru_scan_with_resets,
)

log = logging.getLogger(__name__)

STATE_KEYS = ("h_prop", "h_spatial", "depth_feat", "fresh")
"""Recurrent state of every model; ``pose`` follows with ``NetworkConfig.odometry_prior``
(``GuideActorCritic.state_keys`` is the model's own list)."""
_LOG_2PI = float(torch.log(torch.tensor(2.0 * torch.pi)))


@dataclasses.dataclass
class ActOutput:
    """Result of :meth:`GuideActorCritic.act` for one policy step (B envs)."""

    action: torch.Tensor
    """(B, 3) sampled (or, deterministic, mean) raw twist [vx m/s, vy m/s, wz rad/s]."""
    log_prob: torch.Tensor
    """(B,) log-density of ``action`` under the policy."""
    mean: torch.Tensor
    """(B, 3) mean twist."""
    anchors: dict[str, torch.Tensor]
    """Predicted anchors of the enabled heads: ``vel`` (B, 3) m/s body, ``goal`` / ``spawn``
    (B, 3) [x m, y m, yaw rad] body frame."""
    state: dict[str, torch.Tensor]
    """Recurrent state after this step (see module docstring)."""


@dataclasses.dataclass
class EvalOutput:
    """Result of :meth:`GuideActorCritic.evaluate` over a (T, B) sequence."""

    mean: torch.Tensor
    """(T, B, 3) mean twist."""
    log_std: torch.Tensor
    """(3,) log standard deviation (state independent)."""
    log_prob: torch.Tensor
    """(T, B) log-density of the given actions."""
    entropy: torch.Tensor
    """(T, B) entropy of the action distribution."""
    anchors: dict[str, torch.Tensor]
    """Enabled anchors, (T, B, 3) each."""
    values: torch.Tensor | None
    """(T, B, G) value of each reward group (G = 1 in ``single-critic``); None when the
    critics were skipped (``evaluate(..., values=False)``)."""
    state: dict[str, torch.Tensor]
    """Recurrent state after step T-1."""


def _flattener(obs_seq: Mapping[str, torch.Tensor], t_len: int, b: int):
    """``flat(key)``: ``obs_seq[key]`` (T, B, ...) checked and reshaped to (T*B, ...)."""

    def flat(key: str) -> torch.Tensor:
        x = obs_seq[key]
        if x.shape[:2] != (t_len, b):
            raise ValueError(
                f"obs_seq[{key!r}] must lead with (T, B) = {(t_len, b)}, got {tuple(x.shape)}"
            )
        return x.reshape(t_len * b, *x.shape[2:])

    return flat


def _shape(obs_shapes: Mapping[str, tuple], key: str, ndim: int) -> tuple[int, ...]:
    if key not in obs_shapes:
        raise ConfigError(f"obs_shapes lacks {key!r}; got keys {sorted(obs_shapes)}")
    shape = tuple(int(s) for s in obs_shapes[key])
    if len(shape) != ndim:
        raise ConfigError(f"obs_shapes[{key!r}] must have {ndim} dims (no batch), got {shape}")
    return shape


class ProprioEncoder(nn.Module):
    """Multi-frequency proprio encoder up to the GRU input: (B, 10, P), (B, M, P), (B, 3) -> (B, D)."""

    def __init__(self, cfg: NetworkConfig, frame_dim: int, n_low: int, n_high: int) -> None:
        super().__init__()
        d = cfg.prop_dim
        self.high_enc = mlp(frame_dim, (d,), d)
        self.high_pos = nn.Parameter(torch.zeros(n_high, d))
        self.high_blocks = nn.ModuleList(
            AttentionBlock(d, cfg.prop_heads, cfg.ffn_mult, last_only=i == cfg.high_layers - 1)
            for i in range(cfg.high_layers)
        )
        self.low_enc = mlp(frame_dim + 3, (d,), d)
        self.joint_pos = nn.Parameter(torch.zeros(n_low + 1, d))
        self.joint_blocks = nn.ModuleList(
            AttentionBlock(d, cfg.prop_heads, cfg.ffn_mult, last_only=i == cfg.joint_layers - 1)
            for i in range(cfg.joint_layers)
        )
        nn.init.normal_(self.high_pos, std=0.02)
        nn.init.normal_(self.joint_pos, std=0.02)

    def forward(
        self, prop_low: torch.Tensor, prop_high: torch.Tensor, goal0: torch.Tensor
    ) -> torch.Tensor:
        """prop_low (B, 10, P), prop_high (B, M, P) (already subsampled), goal0 (B, 3) -> (B, D)."""
        x = self.high_enc(prop_high) + self.high_pos
        # the newest frame's token, computed apart (1/M extra work) so that no block slices x
        last = self.high_enc(prop_high[:, -1:]) + self.high_pos[-1:]
        for i, blk in enumerate(self.high_blocks):
            x = blk(x, last if i == 0 else None)
        z_h = x  # (B, 1, D)
        g = goal0[:, None, :].expand(-1, prop_low.shape[1], -1)
        low = self.low_enc(torch.cat([prop_low, g], -1))  # (B, 10, D)
        tokens = torch.cat([low, z_h], 1) + self.joint_pos
        last = z_h + self.joint_pos[-1:]
        for i, blk in enumerate(self.joint_blocks):
            tokens = blk(tokens, last if i == 0 else None)
        return tokens[:, 0]


class DepthCNN(nn.Module):
    """Shared per-frame depth encoder: (N, H, W) in [-0.5, 0.5] -> (N, Dd).

    Stride-2 convolutions with ReLU (cheaper than ELU on the large early feature maps), then a
    linear layer with ELU.
    """

    def __init__(self, cfg: NetworkConfig, hw: tuple[int, int]) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        c = 1
        for ch, k in zip(cfg.depth_channels, cfg.depth_kernels):
            layers += [nn.Conv2d(c, ch, k, stride=2, padding=k // 2), nn.ReLU(inplace=True)]
            c = ch
        self.conv = nn.Sequential(*layers)
        with torch.no_grad():
            flat = self.conv(torch.zeros(1, 1, *hw)).numel()
        self.fc = nn.Sequential(nn.Linear(flat, cfg.depth_dim), nn.ELU())
        # channels-last (NHWC) convolutions run ~2x faster forward+backward on CPU (oneDNN)
        self.conv.to(memory_format=torch.channels_last)

    def forward(self, depth: torch.Tensor) -> torch.Tensor:
        """depth: (N, H, W) -> (N, Dd)."""
        x = depth.unsqueeze(1).contiguous(memory_format=torch.channels_last)
        return self.fc(self.conv(x).flatten(1))


class MultiCritic(nn.Module):
    """``G`` independent privileged value networks, run together.

    critic_vec (N, C), critic_maps (N, 2, 60, 60) -> values (N, G).
    """

    def __init__(
        self, cfg: NetworkConfig, groups: int, vec_dim: int, map_shape: tuple[int, int, int]
    ) -> None:
        super().__init__()
        self.groups = groups
        g = groups
        cin, hh, ww = map_shape
        self.map_in = cin
        # the G critics read the same maps: their first (patchify) layers are one conv with
        # G x c0 output channels, the later layers grouped convs (no weight sharing anywhere)
        layers: list[nn.Module] = [
            nn.Conv2d(cin, cfg.map_channels[0] * g, cfg.map_stride, cfg.map_stride),
            nn.ReLU(inplace=True),
        ]
        c = cfg.map_channels[0]
        for ch in cfg.map_channels[1:]:
            layers += [nn.Conv2d(c * g, ch * g, 3, 2, 1, groups=g), nn.ReLU(inplace=True)]
            c = ch
        self.map_conv = nn.Sequential(*layers).to(memory_format=torch.channels_last)
        with torch.no_grad():
            flat = self.map_conv(torch.zeros(1, cin, hh, ww)).numel() // g
        self.map_fc = GroupedLinear(g, flat, cfg.map_dim)
        self.vec = GroupedMLP(g, vec_dim, (cfg.critic_vec_dim,), cfg.critic_vec_dim, out_act=True)
        self.head = GroupedMLP(g, cfg.critic_vec_dim + cfg.map_dim, cfg.critic_hidden, 1, False)

    def forward(self, critic_vec: torch.Tensor, critic_maps: torch.Tensor) -> torch.Tensor:
        n = critic_vec.shape[0]
        g = self.groups
        m = self.map_conv(critic_maps)  # (N, G*c, h, w), channels-last
        m = m.reshape(n, g, -1).transpose(0, 1)  # (G, N, c*h*w)
        m = F.elu(self.map_fc(m))
        v = self.vec(critic_vec.unsqueeze(0).expand(g, -1, -1))
        out = self.head(torch.cat([v, m], -1))  # (G, N, 1)
        return out[..., 0].t()


class GuideActorCritic(nn.Module):
    """GUIDE actor (with spatial anchors) and privileged multi-critic; implements
    ``guide.contracts.ActorCritic`` (observation keys and anchor targets from there).

    Args:
        cfg: widths / depths (``NETWORK_PRESETS``).
        variant: a name of ``guide.config.networks.VARIANTS`` (unknown -> ConfigError).
        obs_shapes: observation key -> shape without the batch dim, e.g. the env's
            ``obs_shapes``; needs ``prop_low (10, 46)``, ``prop_high (20, 46)``,
            ``depth (8, 30, 43)``, ``goal0 (3,)``, ``critic_vec (C,)``, ``critic_maps (2, 60, 60)``.
        value_groups: reward group names, one value network each (``("sparse", "dense")``);
            ``single-critic`` uses one network whose output is named ``"total"`` (train it on
            the summed reward); ``value_names`` gives the column order of every value tensor.

    Rollout and update (what a PPO trainer does)::

        state = model.initial_state(n, device)
        done_prev = torch.ones(n, dtype=torch.bool)   # the first obs starts an episode
        for t in range(36):
            state0 = state if t == 0 else state0      # keep the state before step 0
            out = model.act(obs, state)               # under torch.no_grad()
            values = model.value(obs)                 # (n, G)
            obs, rew, term, trunc, extras = env.step(out.action)
            done = term | trunc
            state = model.reset_state(out.state, done)
            # store obs_t, out.action, out.log_prob, values, done_prev_t; then done_prev = done
        ev = model.evaluate(obs_seq, state0, done_prev_seq, actions)   # (T, B, ...) mini-batch
        loss = ppo_terms(ev) + model.estimation_loss(ev.anchors, obs_seq)
        state = model.detach_state(state)             # carried into the next rollout

    ``state0`` may be given before or after its reset: envs with ``done_prev[0]`` or
    ``fresh`` set restart at step 0 either way. Variants: ``no-high-freq`` feeds the
    high-frequency branch with ``prop_high[:, stride-1::stride]`` (5 frames at 50 Hz for
    stride 4, ending at the newest frame); ``no-target`` / ``no-spawn`` / ``no-velocity`` drop
    that head (not trained, not an actor input); ``gt-inference`` trains as ``full`` and
    replaces ``goal`` / ``spawn`` by ``goal_b`` / ``spawn_b`` in ``act(deterministic=True)``;
    ``gt-train`` has no anchor heads and reads ``goal_b`` / ``spawn_b`` at every step.

    What a trainer reads of the model (``guide.rl.ppo``; a model for the trainer declares the
    same): the class attributes :attr:`samples_with_generator` and :attr:`has_depth_cache`,
    :attr:`state_keys`, :attr:`value_names` (critic columns), :attr:`anchor_names` (enabled
    heads), the parameter ``log_std (3,)`` (the action std ``exp(log_std)`` of every state) and
    the module ``critic`` (the privileged critics; clipped apart from the actor);
    ``reset_state`` / ``detach_state`` / ``refresh_depth_cache`` return the new state.
    """

    samples_with_generator: ClassVar[bool] = True
    """``act(..., generator=)`` draws the action noise from the given generator (the trainer's
    seeded ``action`` generator); a model without it samples from torch's global RNG."""
    has_depth_cache: ClassVar[bool] = True
    """The recurrent state caches encoded depth frames (``depth_feat``): after a weight update
    the trainer calls :meth:`refresh_depth_cache` before the next rollout."""

    def __init__(
        self,
        cfg: NetworkConfig,
        variant: str,
        obs_shapes: Mapping[str, tuple],
        value_groups: tuple[str, ...] = ("sparse", "dense"),
    ) -> None:
        super().__init__()
        if not isinstance(cfg, NetworkConfig):
            raise ConfigError(f"cfg must be a NetworkConfig, got {type(cfg).__name__}")
        self.cfg = cfg
        self.variant = variant
        self.spec: VariantSpec = get_variant(variant)
        value_groups = tuple(value_groups)
        if not value_groups:
            raise ConfigError("value_groups must name at least one reward group")
        self.value_groups = value_groups
        self.value_names = value_groups if self.spec.multi_critic else ("total",)

        n_low, pdim = _shape(obs_shapes, "prop_low", 2)
        n_high, pdim_h = _shape(obs_shapes, "prop_high", 2)
        n_frames, dh, dw = _shape(obs_shapes, "depth", 3)
        (gdim,) = _shape(obs_shapes, "goal0", 1)
        (cdim,) = _shape(obs_shapes, "critic_vec", 1)
        map_shape = _shape(obs_shapes, "critic_maps", 3)
        if pdim != pdim_h:
            raise ConfigError(f"prop_low frames ({pdim}) and prop_high frames ({pdim_h}) differ")
        if gdim != 3:
            raise ConfigError(f"goal0 must be (3,) [x, y, yaw], got ({gdim},)")
        self.frame_dim, self.n_low, self.n_high, self.n_frames = pdim, n_low, n_high, n_frames
        self.depth_hw = (dh, dw)
        if self.spec.high_freq:
            self.high_index = None
        else:
            stride = cfg.no_high_freq_stride
            idx = torch.arange(n_high - 1, -1, -stride).flip(0)
            self.register_buffer("high_index", idx, persistent=False)
        n_high_eff = n_high if self.spec.high_freq else int(self.high_index.numel())

        self.anchor_names = tuple(
            name
            for name, on in (
                ("vel", self.spec.predict_vel),
                ("goal", self.spec.predict_goal),
                ("spawn", self.spec.predict_spawn),
            )
            if on
        )
        if cfg.odometry_prior and cfg.odometry_velocity == "head" and "vel" not in self.anchor_names:
            raise ValueError(
                f"odometry_velocity='head' integrates the velocity head; variant {variant!r} has none"
            )
        self.prop = ProprioEncoder(cfg, pdim, n_low, n_high_eff)
        self.prop_gru = nn.GRU(cfg.prop_dim, cfg.prop_gru_dim)
        self.anchor_heads = nn.ModuleDict(
            {k: mlp(cfg.prop_gru_dim, cfg.anchor_hidden, 3) for k in self.anchor_names}
        )
        self.depth_cnn = DepthCNN(cfg, (dh, dw))
        self.depth_pos = nn.Parameter(torch.zeros(n_frames, cfg.depth_dim))
        nn.init.normal_(self.depth_pos, std=0.02)
        self.depth_blocks = nn.Sequential(
            *[
                AttentionBlock(cfg.depth_dim, cfg.depth_heads, cfg.ffn_mult)
                for _ in range(cfg.depth_layers)
            ]
        )
        self.cross = CrossAttention(cfg.prop_gru_dim, cfg.depth_dim, cfg.depth_heads, cfg.ffn_mult)
        self.spatial_gru = nn.GRU(cfg.depth_dim, cfg.spatial_gru_dim)
        n_anchor_in = 3 * len(self.anchor_names) + (6 if self.spec.gt_train else 0)
        self.actor = mlp(cfg.spatial_gru_dim + n_anchor_in + pdim, cfg.actor_hidden, ACTION_DIM)
        self.log_std = nn.Parameter(torch.full((ACTION_DIM,), float(cfg.init_log_std)))
        self.critic = MultiCritic(cfg, len(self.value_names), cdim, map_shape)
        self.scaling = InputScaling(pdim, cdim, cfg.input_scaling, cfg.time_saturation_s)
        # small last actor layer: initial actions near zero
        with torch.no_grad():
            self.actor[-1].weight.mul_(0.01)
            self.actor[-1].bias.zero_()
            if cfg.odometry_prior:  # the pose heads start as zero corrections to the prior
                for k in ("goal", "spawn"):
                    if k in self.anchor_heads:
                        self.anchor_heads[k][-1].weight.zero_()
                        self.anchor_heads[k][-1].bias.zero_()

    @property
    def state_keys(self) -> tuple[str, ...]:
        """Names of this model's recurrent state tensors (``initial_state`` order)."""
        return STATE_KEYS + (("pose",) if self.cfg.odometry_prior else ())

    def _odometry_velocity(self, anchors: Mapping[str, torch.Tensor]) -> torch.Tensor | None:
        """The velocity the odometry prior integrates: the velocity head's (``"head"``) or
        None (the frames' commands)."""
        return anchors["vel"] if self.cfg.odometry_velocity == "head" else None

    def _with_prior(
        self, anchors: dict[str, torch.Tensor], pose: torch.Tensor, goal0: torch.Tensor
    ) -> dict[str, torch.Tensor]:
        """Anchors with the odometry prior added to the goal / spawn corrections."""
        if not self.cfg.odometry_prior:
            return anchors
        goal, spawn = odometry.anchors_from_pose(pose, goal0)
        out = dict(anchors)
        for k, prior in (("goal", goal), ("spawn", spawn)):
            if k in out:
                out[k] = out[k] + prior
        return out

    # ------------------------------------------------------------------ state
    def initial_state(self, batch: int, device: torch.device | str) -> dict[str, torch.Tensor]:
        """Zero recurrent state for ``batch`` envs, marked fresh (see module docstring)."""
        cfg = self.cfg
        state = {
            "h_prop": torch.zeros(batch, cfg.prop_gru_dim, device=device),
            "h_spatial": torch.zeros(batch, cfg.spatial_gru_dim, device=device),
            "depth_feat": torch.zeros(batch, self.n_frames, cfg.depth_dim, device=device),
            "fresh": torch.ones(batch, device=device),
        }
        if cfg.odometry_prior:
            state["pose"] = torch.zeros(batch, 4 if cfg.odometry_gyro_bias else 3, device=device)
        return state

    @staticmethod
    def reset_state(
        state: Mapping[str, torch.Tensor], done: torch.Tensor
    ) -> dict[str, torch.Tensor]:
        """New state with the ``done`` (B,) bool envs reset (zeros, fresh); others untouched."""
        d = done.to(torch.bool)
        out = {}
        for k, v in state.items():
            m = d.view(-1, *([1] * (v.dim() - 1)))
            fill = torch.ones_like(v) if k == "fresh" else torch.zeros_like(v)
            out[k] = torch.where(m, fill, v)
        return out

    @torch.no_grad()
    def refresh_depth_cache(
        self, state: Mapping[str, torch.Tensor], depth: torch.Tensor
    ) -> dict[str, torch.Tensor]:
        """The state with its depth-feature cache re-encoded by the *current* depth CNN.

        ``act`` encodes only the newest frame and takes the 7 older features from
        ``state["depth_feat"]``; after a parameter update those were made by the old CNN, while
        :meth:`evaluate` re-encodes the first step's whole window with the new one. Call this
        with the current observation's ``depth (B, 8, 30, 43)`` whenever the weights changed
        (the trainer does, before each rollout) so that ``act`` and ``evaluate`` agree exactly.
        Slot 0 of the cache is dropped by the next ``act``; fresh envs are left as they are.
        """
        b, nf = depth.shape[:2]
        if nf != self.n_frames:
            raise ValueError(f"depth must be (B, {self.n_frames}, H, W), got {tuple(depth.shape)}")
        feat = self.depth_cnn(depth.reshape(b * nf, *depth.shape[2:])).view(b, nf, -1)
        cache = torch.cat([feat[:, :1], feat[:, :-1]], 1)  # next act: [1:] + newest = feat
        fresh = state["fresh"].view(-1, 1, 1) > 0.5
        out = dict(state)
        out["depth_feat"] = torch.where(fresh, state["depth_feat"], cache)
        return out

    @staticmethod
    def detach_state(state: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """The same state cut from the autograd graph (between PPO updates / rollouts)."""
        return {k: v.detach() for k, v in state.items()}

    # ------------------------------------------------------------------ pieces
    def _high(self, prop_high: torch.Tensor) -> torch.Tensor:
        return prop_high if self.high_index is None else prop_high.index_select(-2, self.high_index)

    def _depth_tokens(self, window: torch.Tensor) -> torch.Tensor:
        """(N, 8, Dd) frame features -> temporal-attention tokens z_d (N, 8, Dd)."""
        return self.depth_blocks(window + self.depth_pos)

    def _actor_inputs(
        self,
        z_s: torch.Tensor,
        anchors: Mapping[str, torch.Tensor],
        p_last: torch.Tensor,
        goal_gt: torch.Tensor | None,
        spawn_gt: torch.Tensor | None,
        use_gt: bool,
    ) -> torch.Tensor:
        sc = self.scaling
        parts = [z_s]
        for k in self.anchor_names:
            a = anchors[k]
            if use_gt and k == "goal":
                a = goal_gt
            elif use_gt and k == "spawn":
                a = spawn_gt
            parts.append(a if k == "vel" else sc.pose(a))
        if self.spec.gt_train:
            parts += [sc.pose(goal_gt), sc.pose(spawn_gt)]
        parts.append(sc.frames(p_last))
        return torch.cat(parts, -1)

    def _need(self, obs: Mapping[str, torch.Tensor], keys: tuple[str, ...]) -> None:
        missing = [k for k in keys if k not in obs]
        if missing:
            raise ValueError(f"obs lacks {missing}; needed {list(keys)}, got {sorted(obs)}")

    def _step(
        self,
        prop_low: torch.Tensor,
        prop_high: torch.Tensor,
        depth_new: torch.Tensor,
        goal0: torch.Tensor,
        state: Mapping[str, torch.Tensor],
        goal_gt: torch.Tensor | None,
        spawn_gt: torch.Tensor | None,
        use_gt: bool,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor], dict[str, torch.Tensor]]:
        """One policy step; returns (mean (B, 3), anchors, new state). Export-safe."""
        sc = self.scaling
        tok = self.prop(sc.frames(prop_low), sc.frames(self._high(prop_high)), sc.pose(goal0))
        z_p = self.prop_gru(tok.unsqueeze(0), state["h_prop"].unsqueeze(0))[0][0]
        anchors = {k: head(z_p) for k, head in self.anchor_heads.items()}
        pose = None
        if self.cfg.odometry_prior:
            pose = odometry.integrate_step(
                state["pose"], prop_high, state["fresh"], self.cfg.proprio_dt,
                self._odometry_velocity(anchors), self.cfg.odometry_gyro_bias,
            )  # fmt: skip
            anchors = self._with_prior(anchors, pose, goal0)
        f_new = self.depth_cnn(depth_new).unsqueeze(1)  # (B, 1, Dd)
        fresh = state["fresh"].view(-1, 1, 1) > 0.5
        rolled = torch.cat([state["depth_feat"][:, 1:], f_new], 1)
        window = torch.where(fresh, f_new.expand_as(rolled), rolled)
        c = self.cross(z_p, self._depth_tokens(window))
        z_s = self.spatial_gru(c.unsqueeze(0), state["h_spatial"].unsqueeze(0))[0][0]
        x = self._actor_inputs(z_s, anchors, prop_low[:, -1], goal_gt, spawn_gt, use_gt)
        mean = self.actor(x)
        new_state = {
            "h_prop": z_p,
            "h_spatial": z_s,
            "depth_feat": window,
            "fresh": torch.zeros_like(state["fresh"]),
        }
        if pose is not None:
            new_state["pose"] = pose
        return mean, anchors, new_state

    # ------------------------------------------------------------------ public API
    def act(
        self,
        obs: Mapping[str, torch.Tensor],
        state: Mapping[str, torch.Tensor],
        deterministic: bool = False,
        generator: torch.Generator | None = None,
        use_ground_truth: bool | None = None,
    ) -> ActOutput:
        """One policy step for B envs.

        Args:
            obs: ``prop_low (B, 10, 46)``, ``prop_high (B, 20, 46)``, ``depth (B, 8, 30, 43)``
                (only the newest frame ``depth[:, -1]`` is encoded; older ones come from the
                feature cache in ``state``), ``goal0 (B, 3)``; plus ``goal_b``, ``spawn_b`` (B, 3)
                for ``gt-train`` and for ``gt-inference`` when ground truth is used.
            state: recurrent state from :meth:`initial_state` / the previous step, already
                passed through :meth:`reset_state` for envs whose episode restarted.
            deterministic: return the mean instead of a sample.
            generator: torch generator for the action noise (seeded determinism).
            use_ground_truth: ``gt-inference`` only: replace the target / spawn predictions by
                ``goal_b`` / ``spawn_b``. Default (None): True iff ``deterministic``.

        Returns:
            ActOutput (action, log_prob, mean, anchors, state).
        """
        self._need(obs, ACTOR_KEYS)
        use_gt = self.spec.gt_inference and (
            deterministic if use_ground_truth is None else use_ground_truth
        )
        if self.spec.gt_train or use_gt:
            self._need(obs, ORACLE_KEYS)
        gt_g, gt_s = (obs.get(k) for k in ORACLE_KEYS)
        mean, anchors, new_state = self._step(
            obs["prop_low"], obs["prop_high"], obs["depth"][:, -1], obs["goal0"], state,
            gt_g, gt_s, use_gt,
        )  # fmt: skip
        std = self.log_std.exp()
        if deterministic:
            action = mean
        else:
            noise = torch.randn(
                mean.shape, generator=generator, device=mean.device, dtype=mean.dtype
            )
            action = mean + std * noise
        return ActOutput(action, self._log_prob(action, mean), mean, anchors, new_state)

    def _log_prob(self, action: torch.Tensor, mean: torch.Tensor) -> torch.Tensor:
        z = (action - mean) * torch.exp(-self.log_std)
        return (-0.5 * z.square() - self.log_std - 0.5 * _LOG_2PI).sum(-1)

    def entropy_value(self) -> torch.Tensor:
        """Entropy of the (state-independent) action Gaussian, a scalar in nats."""
        return (0.5 + 0.5 * _LOG_2PI + self.log_std).sum()

    def value(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """Critic values (B, G) from ``critic_vec (B, C)`` and ``critic_maps (B, 2, 60, 60)``;
        columns in the order of ``value_names``."""
        self._need(obs, CRITIC_KEYS)
        return self.critic(self.scaling.critic(obs["critic_vec"]), obs["critic_maps"])

    def evaluate(
        self,
        obs_seq: Mapping[str, torch.Tensor],
        state0: Mapping[str, torch.Tensor],
        done_prev: torch.Tensor,
        actions: torch.Tensor,
        reencode_depth: bool = False,
        values: bool = True,
    ) -> EvalOutput:
        """Replay whole (T, B) sequences (PPO update), batched over time except the two GRU scans.

        Args:
            obs_seq: every ``act`` key and ``critic_vec``, ``critic_maps`` with (T, B, ...)
                leading dims (``goal_b``, ``spawn_b`` too for ``gt-train``). Instead of
                ``depth`` (T, B, 8, H, W) it may hold the compact ``depth_seq``
                (8 - 1 + T, B, H, W): step 0's window, then the newest frame of each later step
                (all the replay reads; what imitation buffers store).
            state0: recurrent state before step 0 (as it was given to ``act`` at step 0, or before
                its reset); envs with ``fresh`` set are treated as restarting at step 0.
            done_prev: (T, B) bool; ``done_prev[t]`` True means the episode ended after step t-1
                and the state was reset before step t (``obs_seq[t]`` is a first observation).
                ``done_prev[0]`` refers to the end of the previous rollout.
            actions: (T, B, 3) actions taken.
            reencode_depth: reference path: encode all 8 frames of every step's depth window
                instead of ``depth[0]`` plus each step's newest frame (the results agree when the
                depth histories follow the env contract).
            values: False skips the critics (``values`` is then None; imitation needs none).

        Returns:
            EvalOutput; ``anchors`` are predictions (never ground truth: ``gt-inference`` trains
            as ``full``).
        """
        compact = "depth_seq" in obs_seq and not reencode_depth
        keys = tuple(k for k in ACTOR_KEYS if not (compact and k == "depth"))
        self._need(obs_seq, keys + (CRITIC_KEYS if values else ()))
        if self.spec.gt_train:
            self._need(obs_seq, ORACLE_KEYS)
        t_len, b = done_prev.shape
        if actions.shape != (t_len, b, ACTION_DIM):
            raise ValueError(
                f"actions must be (T, B, 3) = {(t_len, b, 3)}, got {tuple(actions.shape)}"
            )
        reset = done_prev.to(torch.bool).clone()
        reset[0] |= state0["fresh"] > 0.5
        state = self.reset_state(state0, reset[0])
        tb = t_len * b
        flat = _flattener(obs_seq, t_len, b)
        prop_low = flat("prop_low")
        layout = fragment_layout(reset)  # shared by both GRU scans: one host sync
        z_p, h_p, anchors, pose = self._prop_sequence(obs_seq, state, reset, layout)
        z_p_flat = z_p.reshape(tb, -1)
        window = self._depth_windows(obs_seq, reset, compact, reencode_depth).reshape(
            tb, self.n_frames, -1
        )
        c = self.cross(z_p_flat, self._depth_tokens(window))
        z_s, h_s = gru_scan_with_resets(
            self.spatial_gru, c.view(t_len, b, -1), state["h_spatial"], reset, layout
        )

        gt_g, gt_s = (flat(k) for k in ORACLE_KEYS) if self.spec.gt_train else (None, None)
        anchors_flat = {k: v.reshape(tb, 3) for k, v in anchors.items()}
        x = self._actor_inputs(
            z_s.reshape(tb, -1), anchors_flat, prop_low[:, -1], gt_g, gt_s, False
        )
        mean = self.actor(x).view(t_len, b, ACTION_DIM)
        log_prob = self._log_prob(actions, mean)
        entropy = self.entropy_value().expand(t_len, b)
        vals = None
        if values:
            vals = self.critic(self.scaling.critic(flat("critic_vec")), flat("critic_maps"))
            vals = vals.view(t_len, b, -1)
        final = {
            "h_prop": h_p,
            "h_spatial": h_s,
            "depth_feat": window.view(t_len, b, self.n_frames, -1)[-1],
            "fresh": torch.zeros_like(state["fresh"]),
        }
        if pose is not None:
            final["pose"] = pose[-1]
        return EvalOutput(mean, self.log_std, log_prob, entropy, anchors, vals, final)

    def _prop_sequence(
        self, obs_seq: Mapping[str, torch.Tensor], state: Mapping[str, torch.Tensor],
        reset: torch.Tensor, layout: FragmentLayout | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, dict[str, torch.Tensor], torch.Tensor | None]:
        """Proprio branch over (T, B): ``(z_p (T, B, Hp), h_last (B, Hp), anchors {k: (T, B,
        3)}, poses (T, B, 3) or None)``; ``state`` (``h_prop``, ``pose``) already reset where
        ``reset[0]``; ``layout``: ``fragment_layout(reset)`` if the caller has it."""
        t_len, b = reset.shape
        flat = _flattener(obs_seq, t_len, b)
        sc = self.scaling
        tok = self.prop(
            sc.frames(flat("prop_low")),
            sc.frames(self._high(flat("prop_high"))),
            sc.pose(flat("goal0")),
        )
        z_p, h_p = gru_scan_with_resets(
            self.prop_gru, tok.view(t_len, b, -1), state["h_prop"], reset, layout
        )
        z_flat = z_p.reshape(t_len * b, -1)
        anchors = {k: head(z_flat).view(t_len, b, 3) for k, head in self.anchor_heads.items()}
        pose = None
        if self.cfg.odometry_prior:
            pose = odometry.integrate_sequence(
                state["pose"], obs_seq["prop_high"], reset, self.cfg.proprio_dt,
                self._odometry_velocity(anchors), self.cfg.odometry_gyro_bias,
            )  # fmt: skip
            anchors = self._with_prior(anchors, pose, obs_seq["goal0"])
        return z_p, h_p, anchors, pose

    def _depth_windows(
        self,
        obs_seq: Mapping[str, torch.Tensor],
        reset: torch.Tensor,
        compact: bool,
        reencode: bool,
    ) -> torch.Tensor:
        """Encoded depth windows ``(T, B, 8, Dd)`` of a replayed sequence, each frame encoded
        once (or every window frame again with ``reencode``)."""
        t_len, b = reset.shape
        nf = self.n_frames
        if reencode:
            depth = obs_seq["depth"]
            hw = depth.shape[3:]
            return self.depth_cnn(depth.reshape(t_len * b * nf, *hw)).view(t_len, b, nf, -1)
        if compact:
            frames = obs_seq["depth_seq"]  # (nf - 1 + T, B, H, W)
            if frames.shape[:2] != (nf - 1 + t_len, b):
                raise ValueError(
                    f"obs_seq['depth_seq'] must lead with (8 - 1 + T, B) = {(nf - 1 + t_len, b)}, "
                    f"got {tuple(frames.shape)}"
                )
            seq = self.depth_cnn(frames.reshape(-1, *frames.shape[2:])).view(nf - 1 + t_len, b, -1)
            seq = seq.transpose(0, 1)
        else:
            depth = obs_seq["depth"]
            hw = depth.shape[3:]
            w0 = self.depth_cnn(depth[0].reshape(b * nf, *hw)).view(b, nf, -1)
            parts = [w0]
            if t_len > 1:
                newest = self.depth_cnn(depth[1:, :, -1].reshape((t_len - 1) * b, *hw))
                parts.append(newest.view(t_len - 1, b, -1).transpose(0, 1))
            seq = torch.cat(parts, 1)  # (B, nf - 1 + T, Dd)
        idx = depth_window_index(reset, nf)  # (T, B, nf)
        env = torch.arange(b, device=idx.device).view(1, b, 1)
        return seq[env, idx]

    def estimate_sequence(
        self,
        obs_seq: Mapping[str, torch.Tensor],
        state: Mapping[str, torch.Tensor],
        done_prev: torch.Tensor,
    ) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
        """The spatial-anchor estimator alone over (T, B): proprio encoder, its GRU, the
        heads and the odometry prior (no depth, no actor, no critic); what estimator
        pretraining trains.

        Args:
            obs_seq: ``prop_low``, ``prop_high``, ``goal0`` with (T, B, ...) leading dims.
            state: ``h_prop`` (B, Hp) (and ``pose`` (B, 3) with the prior) before step 0, as in
                the recurrent state; :meth:`estimator_state` gives the initial one.
            done_prev: (T, B) bool, as in :meth:`evaluate` (``done_prev[0]`` resets ``state``).

        Returns:
            ``(anchors {k: (T, B, 3)}, state after step T-1)``.
        """
        self._need(obs_seq, ESTIMATOR_INPUTS)
        reset = done_prev.to(torch.bool)
        state = self.reset_state(state, reset[0])
        _, h_last, anchors, pose = self._prop_sequence(obs_seq, state, reset)
        out = {"h_prop": h_last}
        if pose is not None:
            out["pose"] = pose[-1]
        return anchors, out

    def estimator_state(self, batch: int, device: torch.device | str) -> dict[str, torch.Tensor]:
        """Initial state of :meth:`estimate_sequence` (the estimator's part of the recurrent
        state)."""
        full = self.initial_state(batch, device)
        return {k: full[k] for k in ("h_prop", "pose") if k in full}

    def estimation_terms(
        self, anchors: Mapping[str, torch.Tensor], obs: Mapping[str, torch.Tensor]
    ) -> dict[str, torch.Tensor]:
        """Per-head estimation losses (scalars) of the enabled heads.

        ``vel``: squared L2 error summed over the 3 components, mean over samples;
        ``goal`` / ``spawn``: Huber (threshold ``cfg.huber_delta``) of the error summed over
        components (x, y and the yaw error wrapped to [-pi, pi]), mean over samples. ``anchors`` (..., 3) each, targets ``vel_b`` / ``goal_b`` / ``spawn_b``
        of the same shape in ``obs``.
        """
        terms = {}
        for k in self.anchor_names:
            target = obs[ANCHOR_KEYS[k]]
            pred = anchors[k]
            if pred.shape != target.shape:
                raise ValueError(
                    f"anchor {k!r} {tuple(pred.shape)} vs target {tuple(target.shape)}"
                )
            if k == "vel":
                terms[k] = (pred - target).square().sum(-1).mean()
            else:  # yaw: the wrapped difference (a raw one jumps by 2 pi at +-pi)
                err = pred - target
                yaw = torch.atan2(torch.sin(err[..., 2:]), torch.cos(err[..., 2:]))
                err = torch.cat([err[..., :2], yaw], -1)
                terms[k] = (
                    F.huber_loss(err, torch.zeros_like(err), reduction="none",
                                 delta=self.cfg.huber_delta)
                    .sum(-1)
                    .mean()
                )  # fmt: skip
        return terms

    def estimation_loss(
        self, anchors: Mapping[str, torch.Tensor], obs: Mapping[str, torch.Tensor]
    ) -> torch.Tensor:
        """``MSE(v) + Huber(g) + Huber(s)`` over the enabled heads (scalar; 0 for ``gt-train``)."""
        terms = self.estimation_terms(anchors, obs)
        if not terms:
            return self.log_std.new_zeros(())
        return torch.stack(list(terms.values())).sum()

    def export_actor(self) -> nn.Module:
        """A deterministic, ONNX-exportable actor module sharing this model's weights.

        See :class:`guide.networks.export.ActorExport` for its inputs and outputs.
        """
        from guide.networks.export import ActorExport

        return ActorExport(self)


def parameter_counts(model: GuideActorCritic) -> dict[str, int]:
    """Trainable parameters per top-level module of ``model`` (plus ``total``)."""
    counts = {name: sum(p.numel() for p in m.parameters()) for name, m in model.named_children()}
    counts["depth_pos"] = model.depth_pos.numel()
    counts["log_std"] = model.log_std.numel()
    counts["total"] = sum(p.numel() for p in model.parameters())
    return counts


def parameter_table(model: GuideActorCritic) -> str:
    """A printable table of :func:`parameter_counts`, with actor / critic subtotals."""
    counts = parameter_counts(model)
    critic = counts["critic"]
    lines = [f"GuideActorCritic variant={model.variant}", f"{'module':<16}{'params':>12}"]
    lines += [f"{k:<16}{v:>12,}" for k, v in counts.items() if k != "total"]
    lines.append(f"{'actor (all)':<16}{counts['total'] - critic:>12,}")
    lines.append(f"{'total':<16}{counts['total']:>12,}")
    return "\n".join(lines)
