"""Trainer configs: PPO hyper-parameters (paper Table 3), the runner, and the whole training run.

``TrainConfig`` = env + network + the stages (estimator, dagger, ppo) + runner + variant + seed;
``TRAIN_PRESETS`` holds the named runs (``smoke`` for tests, ``cpu`` for the staged recipe on a
2-core laptop, ``cpu-ppo`` for plain PPO there, ``paper`` for 2,048 envs on a GPU).
"""

from __future__ import annotations

import dataclasses
import math

from guide.config.base import ConfigError, check_device_name, select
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
    critic_warmup_iterations: int = 0
    """First iterations of the stage that train only the critics (actor, estimator and
    ``log_std`` frozen, learning rate not adapted): after a warm start, the policy's first
    updates then use fitted values instead of a random critic's."""
    warm_start_std: float = 0.2
    """Action standard deviation [m/s, rad/s] the policy starts the PPO stage with after a
    warm start (an imitation stage leaves ``log_std`` untrained)."""
    freeze_estimator: bool = False
    """Leave the spatial-anchor estimator (proprio encoder, its GRU, the anchor heads) as the
    warm start left it: neither the policy gradient nor the anchor loss moves it (30 minutes
    of PPO from the DAgger warm start degraded its target estimate 0.22 -> 0.35 m)."""

    def __post_init__(self) -> None:
        positive = ("num_steps", "num_epochs", "num_mini_batches")
        if self.critic_warmup_iterations < 0 or self.warm_start_std <= 0:
            raise ConfigError("ppo.critic_warmup_iterations >= 0 and warm_start_std > 0 needed")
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
    """Training iterations (rollout + update) to reach, >= 1; a resumed run continues up to it."""
    device: str = "cpu"
    """Torch device (``cpu``, ``cuda``, ``cuda:N``, ``mps``); under torchrun each rank uses its
    local GPU."""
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
    """Stop (with a checkpoint) after this much wall time [s]: the iterations with their
    logging and checkpoint writes, counted over resumes; 0 = no limit."""
    progress: bool = True
    """Show a tqdm progress bar with ETA (rank 0)."""
    tensorboard: bool = True
    """Write TensorBoard event files in the run directory (rank 0)."""
    torch_threads: int = 0
    """``torch.set_num_threads`` for this process; 0 = leave torch's default."""

    def __post_init__(self) -> None:
        if self.num_envs < 1 or self.iterations < 1:
            raise ConfigError(
                f"runner.num_envs (--num-envs) and runner.iterations (--iterations) must be "
                f">= 1; got {self.num_envs}, {self.iterations}"
            )
        check_device_name(self.device, "runner.device (--device)")
        if self.save_interval < 1 or self.log_interval < 1 or self.keep_interval < 0:
            raise ConfigError(
                "runner.save_interval and runner.log_interval must be >= 1, runner.keep_interval "
                f">= 0; got {self.save_interval}, {self.log_interval}, {self.keep_interval}"
            )


@dataclasses.dataclass(frozen=True)
class EstimatorConfig:
    """Stage ``estimator``: supervised pretraining of the spatial-anchor estimator (proprio
    encoder, its GRU, the three heads) on rollouts of a randomized scripted driver
    (``guide.envs.teachers.ExcitationDriver``); no depth, no actor, no critic. Or, with
    ``driver="policy"`` and ``fit="velocity-head"``, the velocity head alone refitted on the
    policy's own rollouts."""

    iterations: int = 200
    """Chunks to collect and train on (stop early with ``max_time_s``)."""
    max_time_s: float = 0.0
    """Wall-time budget of the stage [s]: its iterations with their logging and checkpoint
    writes, counted over resumes; 0 = no limit."""
    num_envs: int = 128
    """Parallel envs of the stage (cheap: no depth rendering)."""
    num_steps: int = 600
    """Policy steps per collection (600 = 60 s, the evaluation's time limit)."""
    restart: bool = True
    """Restart every env before each collection, so every replayed sequence begins at an
    episode start (False: carry the envs and the GRU state from one collection to the next,
    truncated backpropagation through time; measured far slower to learn, docs/training.md)."""
    episode_length_s: float = 60.0
    """Episode time limit [s]: the evaluation's, so the estimator sees late-episode states
    (an episode also ends 2 s after success, like the benchmark's at arrival)."""
    num_epochs: int = 2
    """Passes over each chunk."""
    num_mini_batches: int = 32
    """Mini-batches (of whole env sequences) per pass: many small steps learn faster here
    than few large ones."""
    learning_rate: float = 1e-3
    """Adam learning rate."""
    max_grad_norm: float = 1.0
    """Gradient-norm clip."""
    backends: tuple[str, ...] = ()
    """Locomotion backends the stage collects on (``"surrogate"``, ``"mujoco"``); empty = the
    env's. With several, the stage holds one env of ``num_envs`` per backend,
    every collection runs on each and the mini-batches mix them, so the estimator learns the
    proprioception of each (the MuJoCo backend's legs slip and its base bobs as physics makes
    it; the surrogate's do not) without forgetting the other. Several need ``restart``."""
    driver: str = "excitation"
    """Who moves the robot: ``"excitation"`` (``guide.envs.teachers.ExcitationDriver``, no
    depth rendered) or ``"policy"`` (the model's own actor, deterministic as in the benchmark,
    the env rendering depth): the states the policy itself reaches, where its estimate is
    read. ``"policy"`` needs ``restart``."""
    fit: str = "estimator"
    """What the stage fits: ``"estimator"`` (encoder, GRU and heads, every sequence replayed
    from its start) or ``"velocity-head"`` (the velocity head alone, on the proprio GRU's
    outputs recorded in the collection, shuffled over steps and envs; ``num_mini_batches``
    then splits samples, not sequences): recalibrates the velocity estimate to a backend
    without moving what the actor reads from the GRU."""
    height_amplitude_scale: tuple[float, float] = (1.0, 1.0)
    """The stage's surrogate envs draw the base's height bob per episode with this amplitude
    factor and ... (``LocomotionConfig.height_amplitude_scale``; the other stages and the
    benchmark keep ``env.locomotion``'s)"""
    height_phase_jitter: float = 0.0
    """... this phase offset [rad] (``LocomotionConfig.height_phase_jitter``): a bob that is
    not a fixed function of the gait phase, so the velocity head has to read the height off
    the legs, as it must on MuJoCo."""

    def __post_init__(self) -> None:
        for name in ("num_envs", "num_steps", "num_epochs", "num_mini_batches"):
            if getattr(self, name) < 1:
                raise ConfigError(f"estimator.{name} must be >= 1; got {getattr(self, name)}")
        if self.iterations < 0 or self.learning_rate <= 0:
            raise ConfigError("estimator.iterations must be >= 0 and learning_rate > 0")
        names = (self.backends,) if isinstance(self.backends, str) else tuple(self.backends)
        object.__setattr__(self, "backends", names)
        unknown = [b for b in self.backends if b not in ("surrogate", "mujoco")]
        if unknown:
            raise ConfigError(f"estimator.backends: unknown backend(s) {unknown}; "
                              "choose from 'surrogate', 'mujoco'")  # fmt: skip
        if len(self.backends) > 1 and not self.restart:
            raise ConfigError("estimator.backends with several backends needs estimator.restart")
        if self.driver not in ("excitation", "policy"):
            raise ConfigError(
                f"estimator.driver must be 'excitation' or 'policy'; got {self.driver!r}"
            )
        if self.fit not in ("estimator", "velocity-head"):
            raise ConfigError(
                f"estimator.fit must be 'estimator' or 'velocity-head'; got {self.fit!r}"
            )
        if self.driver == "policy" and not self.restart:
            raise ConfigError("estimator.driver='policy' needs estimator.restart")
        scale = tuple(self.height_amplitude_scale)
        if len(scale) != 2 or not 0 <= scale[0] <= scale[1] or self.height_phase_jitter < 0:
            raise ConfigError("estimator.height_amplitude_scale must be (low, high) with "
                              "0 <= low <= high, and height_phase_jitter >= 0")  # fmt: skip


@dataclasses.dataclass(frozen=True)
class DaggerConfig:
    """Stage ``dagger``: imitation of the privileged teacher (``guide.envs.teachers``) at the
    states the student reaches, plus the anchor loss; recurrent sequences replayed as in PPO."""

    iterations: int = 300
    """Rollouts to collect and train on (stop early with ``max_time_s``)."""
    max_time_s: float = 0.0
    """Wall-time budget of the stage [s]: its iterations with their logging and checkpoint
    writes, counted over resumes; 0 = no limit."""
    num_steps: int = 36
    """Policy steps per rollout (sequence length of the replay)."""
    teacher: str = "field"
    """``"field"`` (geodesic field of the true map) or ``"explorer"`` (plans on what the
    camera has seen)."""
    beta_start: float = 1.0
    """Probability that the teacher's action is executed instead of the student's, at the
    start (per env and step)."""
    beta_end: float = 0.0
    """... decayed linearly to this ..."""
    beta_iterations: int = 150
    """... over this many iterations ..."""
    beta_time_fraction: float = 0.0
    """... or, when > 0 and the stage has a time budget, over this fraction of it (a schedule
    that fits any budget: the demo's minutes as well as hours)."""
    curriculum_beta: float = 1.0
    """The env's curricula (terrain rows, goal range) move only in rollouts whose ``beta`` is
    at most this: the teacher's successes would otherwise promote the student to rows it
    cannot drive yet; 1: in every rollout."""
    teacher_hold_radius: float = 0.12
    """The field teacher's final approach walks to the goal's position and turns to its
    heading only within this distance [m]; 0: position and heading at once from 0.6 m, with
    lateral steps (the rule before 2026-12-17)."""
    teacher_behind: float = 2.5
    """The field teacher keeps its last turn direction while the carrot is more than this far
    behind [rad]; >= pi: no commitment (the rule before 2026-12-17)."""
    teacher_contact_behind: float = 0.0
    """... this far instead while the base is in contact [rad]; 0: ``teacher_behind``."""
    teacher_escape: float = 0.0
    """Nearer an obstacle than this [m], the field teacher's label also steps away from it and
    turns slower (``FieldTeacher.escape``, from the footprint's half-width to this clearance);
    0: off."""
    teacher_follows_student: bool = False
    """The direction the field teacher commits to (``teacher_behind``) is the one of the
    executed turn, the student's where it acts, instead of the teacher's own last label."""
    turn_overshoot: float = 1.0
    """Yaw-rate labels at their env's limit (``a_max``, where the teacher turns as fast as it
    may) are regressed at this many times the limit; what is executed, the teacher's action
    included, is clipped at the limit as before. Where the student cannot tell which way the
    teacher will turn, a squared loss averages the two directions into a slow turn; with
    labels past the limit, mostly agreeing ones average back to about the limit. 1: the labels
    as the teacher gives them."""
    student_noise: float = 0.1
    """Std of Gaussian noise added to the student's executed action [m/s, rad/s]."""
    buffer_rollouts: int = 32
    """Rollouts kept: the aggregated data set, first in first out (about 27 MB per rollout of
    128 envs x 36 steps, stored in float16)."""
    updates_per_iteration: int = 8
    """Gradient steps per iteration, each on a mini-batch of whole sequences drawn from a
    random rollout of the buffer."""
    num_mini_batches: int = 4
    """A mini-batch holds ``num_envs / num_mini_batches`` envs' sequences."""
    learning_rate: float = 5e-4
    """Adam learning rate."""
    learning_rate_end_scale: float = 1.0
    """The learning rate falls linearly from ``learning_rate`` to this many times it by the
    end of the stage (its time budget when it has one, else its ``iterations``); 1: constant."""
    max_grad_norm: float = 1.0
    """Gradient-norm clip."""
    estimation_coef: float = 5.0
    """Weight of the anchor loss next to the imitation loss."""
    freeze_estimator: bool = False
    """Leave the spatial-anchor estimator (proprio encoder, its GRU, the anchor heads) as the
    stage found it: neither the imitation loss nor the anchor loss moves it (after an
    ``estimator`` stage on backends this stage does not run, ``estimator.backends``)."""
    action_weights: tuple[float, float, float] = (1.0, 2.0, 1.0)
    """Weights of the squared imitation error per action axis (vx, vy, wz)."""
    collision_weight: float = 0.0
    """Extra weight of the imitation error at the steps that lead into a collision: a step's
    weight is ``1 + collision_weight`` when its env collides within ``collision_horizon`` steps
    of it in the same episode (contact steps included), else 1; the loss is the weighted mean.
    0: every step weighs the same."""
    collision_horizon: int = 10
    """... within this many policy steps [steps]."""
    detour_weight: float = 0.0
    """Extra weight of the imitation error at the steps where the field teacher's route leads
    away from the goal (its carrot more than 90 deg from the goal's direction:
    ``FieldTeacher.detour``), added to the collision weight: ``1 + detour_weight`` there. Out
    of a dead end the student's own pull is toward the goal; these are the labels it must
    follow against it. 0: off."""
    ema_decay: float = 0.0
    """The stage hands on an exponential moving average of the trained weights, updated
    after every iteration's update: ``avg = ema_decay * avg + (1 - ema_decay) * weights``,
    starting from the weights the stage began with (an average over about ``1 / (1 -
    ema_decay)`` iterations); the student acts with the current weights throughout. 0: the
    final weights, not averaged. The starting weights keep ``ema_decay ** iterations`` of the
    average: from scratch, 0.995 over 572 iterations kept 5.7 % of the untrained ones and
    lost 15 points on the shipping protocol (docs/training.md, the fifth lineage); 0.99 over
    the thousand iterations of a first run keeps nothing of them."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.ema_decay < 1.0:
            raise ConfigError(f"dagger.ema_decay must be in [0, 1); got {self.ema_decay}")
        names = ("num_steps", "buffer_rollouts", "updates_per_iteration", "num_mini_batches",
                 "collision_horizon")  # fmt: skip
        for name in names:
            if getattr(self, name) < 1:
                raise ConfigError(f"dagger.{name} must be >= 1; got {getattr(self, name)}")
        if self.teacher not in ("field", "explorer"):
            raise ConfigError(f"dagger.teacher must be 'field' or 'explorer'; got {self.teacher!r}")
        betas = (self.beta_start, self.beta_end, self.curriculum_beta)
        if not all(0.0 <= b <= 1.0 for b in betas):
            raise ConfigError("dagger.beta_start, beta_end and curriculum_beta must be in [0, 1]")
        if not math.isfinite(self.turn_overshoot) or self.turn_overshoot < 1.0:
            raise ConfigError(f"dagger.turn_overshoot must be >= 1; got {self.turn_overshoot}")
        if not 0.0 < self.learning_rate_end_scale <= 1.0:
            raise ConfigError("dagger.learning_rate_end_scale must be in (0, 1]; got "
                              f"{self.learning_rate_end_scale}")  # fmt: skip
        if self.teacher_escape < 0:
            raise ConfigError(f"dagger.teacher_escape must be >= 0; got {self.teacher_escape}")
        if self.teacher_hold_radius < 0 or self.teacher_behind <= 0 or self.teacher_contact_behind < 0:
            raise ConfigError(
                "dagger.teacher_hold_radius >= 0, teacher_behind > 0, teacher_contact_behind >= 0"
            )
        if self.collision_weight < 0:
            raise ConfigError(f"dagger.collision_weight must be >= 0; got {self.collision_weight}")
        if self.detour_weight < 0:
            raise ConfigError(f"dagger.detour_weight must be >= 0; got {self.detour_weight}")
        if self.detour_weight and self.teacher != "field":
            raise ConfigError("dagger.detour_weight needs the field teacher (it reads its route)")
        if self.iterations < 0 or self.learning_rate <= 0 or len(self.action_weights) != 3:
            raise ConfigError(
                "dagger.iterations >= 0, learning_rate > 0 and 3 action_weights needed"
            )


STAGES = ("estimator", "dagger", "ppo")
"""Training stages in the order a recipe runs them."""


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
    """Run length, devices, checkpoints and logging (of the ``ppo`` stage; the others take
    ``device``, ``save_interval``, ``progress`` and ``tensorboard`` from it)."""
    stages: tuple[str, ...] = ("ppo",)
    """The recipe: stages run in this order (each a subset of :data:`STAGES`, in order),
    each starting from the weights the previous one ended with."""
    estimator: EstimatorConfig = dataclasses.field(default_factory=EstimatorConfig)
    """Stage ``estimator``."""
    dagger: DaggerConfig = dataclasses.field(default_factory=DaggerConfig)
    """Stage ``dagger``."""
    variant: str = "full"
    """Ablation variant, a name of ``guide.config.networks.VARIANTS``."""
    seed: int = 0
    """Run seed: env layouts and episodes, initial weights, action noise, mini-batch order
    (rank ``r`` of a distributed run uses ``seed + r`` for its env shard and noise)."""
    preset: str = "custom"
    """Name of the ``TRAIN_PRESETS`` entry this config was made from (run names, reports)."""

    def __post_init__(self) -> None:
        select(VARIANTS, self.variant, "variant")
        stages = tuple(self.stages)
        order = [STAGES.index(s) if s in STAGES else -1 for s in stages]
        if not stages or min(order) < 0 or order != sorted(set(order)):
            raise ConfigError(
                f"stages must be a non-empty, ordered subset of {STAGES}; got {stages}"
            )
        half_width = self.env.locomotion.footprint_half_width
        if 0 < self.dagger.teacher_escape <= half_width:
            raise ConfigError(
                f"dagger.teacher_escape ({self.dagger.teacher_escape} m) must exceed the "
                f"footprint's half-width, env.locomotion.footprint_half_width ({half_width} m)"
            )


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
    # the staged CPU recipe (docs/training.md): estimator pretraining without depth, DAgger
    # from the privileged field teacher, then the paper's multi-critic PPO from that warm start
    # (critic warm-up first); the paper's rewards and 60 s episodes. Each stage has a wall-time
    # budget; the iteration counts only bound it.
    "cpu": TrainConfig(
        env=ENV_PRESETS["cpu"],
        network=dataclasses.replace(
            NETWORK_PRESETS["small"], odometry_prior=True, odometry_velocity="head",
            odometry_gyro_bias=True,
        ),
        ppo=PPOConfig(
            num_epochs=3,
            estimation_coef=5.0,
            learning_rate=3e-4,
            critic_warmup_iterations=20,
        ),
        # torch's default threads (all cores), what every accumulation round trained with: on
        # the otherwise idle 2-core machine a DAgger iteration of 72-step sequences ran 1,200
        # samples/s on two threads against 860 on one (docs/training.md)
        runner=RunnerConfig(
            num_envs=128, iterations=10**6, save_interval=10, torch_threads=0, max_time_s=1800.0
        ),
        stages=("estimator", "dagger", "ppo"),
        estimator=EstimatorConfig(iterations=10**6, max_time_s=900.0),
        dagger=DaggerConfig(iterations=10**6, max_time_s=4500.0),
        preset="cpu",
    ),
    # plain PPO on a 2-core laptop, about an hour (~1M samples): the comparison for the staged
    # recipe. Departures from Table 3, measured in 15-min runs (docs/training.md): 3 epochs
    # instead of 5 on 128 envs (the update is ~80 % of an iteration on CPU; more, fresher data
    # per second) and an anchor-loss weight of 5 (the estimator is the bottleneck at this
    # budget: cluttered-easy SR 10.9 % -> 21.9 %); 20 s episodes, so the episode-time input is
    # clamped at 20 s (the benchmark runs 60 s).
    "cpu-ppo": TrainConfig(
        env=ENV_PRESETS["cpu-ppo"],
        network=dataclasses.replace(NETWORK_PRESETS["small"], time_saturation_s=20.0),
        ppo=PPOConfig(num_epochs=3, estimation_coef=5.0),
        # one torch thread: on a shared 2-core CPU two OpenMP threads per process were measured
        # up to ~70x slower per op (barrier spinning); on an idle machine try torch_threads=2
        runner=RunnerConfig(num_envs=128, iterations=400, save_interval=10, torch_threads=1),
        preset="cpu-ppo",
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
