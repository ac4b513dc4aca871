"""Trainer configs: PPO hyper-parameters (paper Table 3), the runner, and the whole training run.

``TrainConfig`` = env + network + ppo + runner + variant + seed; ``TRAIN_PRESETS`` holds the
named runs (``smoke`` for tests, ``cpu`` for a 2-core laptop, ``paper`` for 2,048 envs on a GPU).
"""

from __future__ import annotations

import dataclasses

from guide.config.base import ConfigError, select
from guide.config.env import ENV_PRESETS, EnvConfig
from guide.config.networks import NETWORK_PRESETS, VARIANTS, NetworkConfig


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """Recurrent PPO with Multi-Critic advantages and the spatial-anchor loss."""

    num_steps: int = 36
    """Rollout length per env per iteration [policy steps of 0.1 s]."""
    num_epochs: int = 5
    """Passes over each rollout."""
    num_mini_batches: int = 4
    """Mini-batches per epoch; each holds whole 36-step sequences of ``N / 4`` envs."""
    gamma: float = 0.99
    """Discount per policy step."""
    lam: float = 0.95
    """GAE lambda."""
    clip: float = 0.2
    """PPO ratio clip (also the value clip when ``clip_value_loss``)."""
    entropy_coef: float = 0.01
    """Entropy bonus coefficient."""
    value_coef: float = 1.0
    """Coefficient of the value loss (summed over the reward groups)."""
    normalize_values: bool = True
    """Critics predict returns normalised by running per-group mean / std (the dense returns
    are O(100-1000), the sparse ones O(1)); GAE and advantages stay in reward units."""
    clip_value_loss: bool = False
    """Clip each value prediction to within ``clip`` of its collection value (rsl_rl's default
    is on). Off here: the dense returns are O(100) (progress 60, collision -50 per step), and a
    0.2 clip would let a critic move only 0.2 per iteration."""
    estimation_coef: float = 1.0
    """Coefficient of the spatial-anchor estimation loss ``MSE(v) + Huber(g) + Huber(s)``."""
    learning_rate: float = 1e-3
    """Initial Adam learning rate."""
    schedule: str = "adaptive"
    """``"adaptive"`` (move the LR toward ``desired_kl``) or ``"fixed"``."""
    desired_kl: float = 0.01
    """Target KL divergence per mini-batch for the adaptive schedule."""
    lr_min: float = 1e-5
    """Lower bound of the adaptive learning rate."""
    lr_max: float = 1e-2
    """Upper bound of the adaptive learning rate."""
    lr_factor: float = 1.5
    """Adaptive step: divide by it when KL > 2 * desired, multiply when KL < desired / 2."""
    max_grad_norm: float = 1.0
    """Gradient-norm clip (of the actor's and the critic's parameters each, see below)."""
    separate_critic_grad_clip: bool = True
    """Clip the critic's gradient norm (``model.critic``) apart from the actor's. The GUIDE
    critic shares no weights with the actor; under a joint clip the policy gradient is scaled by
    a factor set by the critic's loss, varying from step to step (Adam cancels a constant factor,
    not a varying one). False: one joint clip over all parameters (rsl_rl)."""
    group_names: tuple[str, ...] = ("sparse", "dense")
    """Reward groups, in the order of ``group_weights`` (must match the env's reward groups)."""
    group_weights: tuple[float, ...] = (1.0, 1.0)
    """Weights ``w_k`` of the per-group advantages in ``normalize(sum_k w_k A^k)``; the
    single-critic variant trains one critic on ``sum_k w_k r^k``."""
    adv_eps: float = 1e-8
    """Added to the advantage standard deviation."""

    def __post_init__(self) -> None:
        positive = ("num_steps", "num_epochs", "num_mini_batches")
        for name in positive:
            if getattr(self, name) < 1:
                raise ConfigError(f"ppo.{name} must be >= 1; got {getattr(self, name)}")
        if self.schedule not in ("adaptive", "fixed"):
            raise ConfigError(f"ppo.schedule must be 'adaptive' or 'fixed'; got {self.schedule!r}")
        if len(self.group_names) != len(self.group_weights) or not self.group_names:
            raise ConfigError(
                f"ppo.group_names {self.group_names} and ppo.group_weights {self.group_weights} "
                "must be non-empty and of equal length"
            )
        if not (0.0 < self.gamma <= 1.0 and 0.0 <= self.lam <= 1.0):
            raise ConfigError(
                f"ppo.gamma in (0, 1] and ppo.lam in [0, 1]; got {self.gamma}, {self.lam}"
            )
        if not (0.0 < self.lr_min <= self.learning_rate <= self.lr_max):
            raise ConfigError(
                f"need 0 < ppo.lr_min <= ppo.learning_rate <= ppo.lr_max; got {self.lr_min}, "
                f"{self.learning_rate}, {self.lr_max}"
            )


@dataclasses.dataclass(frozen=True)
class RunnerConfig:
    """How long, how wide and where a training run goes."""

    num_envs: int = 64
    """Parallel envs per process (rank) ``N``; the global batch is ``N * world_size``."""
    iterations: int = 100
    """Training iterations (rollout + update) to reach; a resumed run continues up to it."""
    device: str = "cpu"
    """Torch device (``cpu``, ``cuda``, ``cuda:1``); under torchrun each rank uses its local GPU."""
    out: str = "runs"
    """Parent folder of run directories."""
    run_name: str = ""
    """Run directory name under ``out``; empty = ``<preset>-<variant>-<UTC time>``."""
    save_interval: int = 50
    """Write ``last.pt`` every this many iterations (and on Ctrl-C / SIGTERM / the end)."""
    keep_interval: int = 0
    """Also keep ``model_<iteration>.pt`` every this many iterations; 0 = never."""
    log_interval: int = 1
    """Write TensorBoard scalars every this many iterations."""
    max_time_s: float = 0.0
    """Stop (with a checkpoint) after this much wall time [s]; 0 = no limit."""
    progress: bool = True
    """Show a tqdm progress bar with ETA (rank 0)."""
    tensorboard: bool = True
    """Write TensorBoard event files in the run directory (rank 0)."""
    torch_threads: int = 0
    """``torch.set_num_threads`` for this process; 0 = leave torch's default."""

    def __post_init__(self) -> None:
        if self.num_envs < 1 or self.iterations < 0:
            raise ConfigError(
                f"runner.num_envs must be >= 1 and runner.iterations >= 0; got {self.num_envs}, "
                f"{self.iterations}"
            )
        if self.save_interval < 1 or self.log_interval < 1 or self.keep_interval < 0:
            raise ConfigError(
                "runner.save_interval and runner.log_interval must be >= 1, runner.keep_interval "
                f">= 0; got {self.save_interval}, {self.log_interval}, {self.keep_interval}"
            )


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """One training run: env + network + PPO + runner + ablation variant + seed."""

    env: EnvConfig = dataclasses.field(default_factory=EnvConfig)
    """The navigation env (terrain, sensors, locomotion, rewards, curricula)."""
    network: NetworkConfig = dataclasses.field(default_factory=NetworkConfig)
    """Widths and depths of the GUIDE actor-critic."""
    ppo: PPOConfig = dataclasses.field(default_factory=PPOConfig)
    """PPO hyper-parameters (paper Table 3)."""
    runner: RunnerConfig = dataclasses.field(default_factory=RunnerConfig)
    """Run length, devices, checkpoints and logging."""
    variant: str = "full"
    """Ablation variant, a name of ``guide.config.networks.VARIANTS``."""
    seed: int = 0
    """Run seed: env layouts and episodes, initial weights, action noise, mini-batch order
    (rank ``r`` of a distributed run uses ``seed + r`` for its env shard and noise)."""
    preset: str = "custom"
    """Name of the ``TRAIN_PRESETS`` entry this config was made from (run names, reports)."""

    def __post_init__(self) -> None:
        select(VARIANTS, self.variant, "variant")


_SMOKE_NET = dataclasses.replace(
    NETWORK_PRESETS["small"],
    prop_dim=16,
    prop_heads=2,
    prop_gru_dim=16,
    anchor_hidden=(16,),
    depth_channels=(4, 8, 8),
    depth_dim=16,
    depth_heads=2,
    spatial_gru_dim=16,
    actor_hidden=(32,),
    critic_hidden=(32,),
    critic_vec_dim=16,
    map_channels=(4, 8),
    map_dim=16,
)

TRAIN_PRESETS: dict[str, TrainConfig] = {
    # seconds: tests and CLI checks
    "smoke": TrainConfig(
        env=ENV_PRESETS["smoke"],
        network=_SMOKE_NET,
        ppo=PPOConfig(num_steps=8, num_epochs=1, num_mini_batches=2),
        runner=RunnerConfig(num_envs=4, iterations=2, save_interval=1, progress=False),
        preset="smoke",
    ),
    # a 2-core laptop run of about an hour (~1M samples). Departures from Table 3, measured in
    # 15-min runs (docs/training.md): 3 epochs instead of 5 on 128 envs (the update is ~80 % of
    # an iteration on CPU; more, fresher data per second) and an anchor-loss weight of 5 (the
    # estimator is the bottleneck at this budget: cluttered-easy SR 10.9 % -> 21.9 %).
    "cpu": TrainConfig(
        env=ENV_PRESETS["cpu"],
        network=NETWORK_PRESETS["small"],
        ppo=PPOConfig(num_epochs=3, estimation_coef=5.0),
        # one torch thread: on a shared 2-core CPU two OpenMP threads per process were measured
        # up to ~70x slower per op (barrier spinning); on an idle machine try torch_threads=2
        runner=RunnerConfig(num_envs=128, iterations=400, save_interval=10, torch_threads=1),
        preset="cpu",
    ),
    # the paper's scale: 2,048 envs on one GPU, Table 3 hyper-parameters
    "paper": TrainConfig(
        env=ENV_PRESETS["paper"],
        network=NETWORK_PRESETS["paper"],
        ppo=PPOConfig(),
        runner=RunnerConfig(num_envs=2048, iterations=20000, device="cuda", save_interval=100),
        preset="paper",
    ),
}
"""Named training runs; ``select(TRAIN_PRESETS, name, "preset")``."""


def get_train_config(name: str) -> TrainConfig:
    """The preset ``name``; an unknown name raises ConfigError listing the valid ones."""
    return select(TRAIN_PRESETS, name, "preset")
