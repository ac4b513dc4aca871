"""Recurrent PPO with Multi-Critic advantages and spatial-anchor supervision.

Sees only the env protocol (``reset`` / ``step`` / ``reward_groups`` / ``obs_shapes``) and the
actor-critic API of :class:`guide.networks.GuideActorCritic`; the supervised stages also use
the env's privileged teachers (``guide.envs.teachers``, ``guide.envs.explorer``).

- :mod:`guide.rl.storage`: :class:`RolloutStorage` (T x N, whole-sequence mini-batches), filled
  one :class:`Transition` per step by the algorithm.
- :mod:`guide.rl.gae`: :func:`compute_gae` (per group, timeout bootstrap),
  :func:`combine_advantages` (``normalize(sum_k w_k A^k)``).
- :mod:`guide.rl.ppo`: :class:`PPO` (``act`` / ``process_env_step`` / ``compute_returns`` /
  ``update``: clipped surrogate, summed value loss, entropy, anchor loss, adaptive LR, gradient
  clip, NaN guard).
- :mod:`guide.rl.runner`: :class:`Runner` (rollouts, logging, checkpoints, signals).
- :mod:`guide.rl.checkpoint`: the atomic checkpoint format (save, load, check, slim, ship).
- :mod:`guide.rl.distributed`: torchrun scale-out (:class:`DistContext`).
- :mod:`guide.rl.stage`, :mod:`guide.rl.estimator`, :mod:`guide.rl.dagger`: the supervised
  training stages.

What assembles env, model and trainer from a ``TrainConfig`` (``make_runner``) and rebuilds a
model from a checkpoint (``load_policy``) is a workflow: :mod:`guide.workflows.factory`.
"""

from guide.rl.checkpoint import CheckpointError, load_checkpoint, slim_checkpoint
from guide.rl.distributed import DistContext, init_distributed
from guide.rl.gae import combine_advantages, compute_gae
from guide.rl.ppo import PPO, NonFiniteLossError
from guide.rl.runner import Runner, TrainingStopped
from guide.rl.storage import MiniBatch, RolloutStorage, Transition

__all__ = [
    "PPO",
    "CheckpointError",
    "DistContext",
    "MiniBatch",
    "NonFiniteLossError",
    "RolloutStorage",
    "Runner",
    "TrainingStopped",
    "Transition",
    "combine_advantages",
    "compute_gae",
    "init_distributed",
    "load_checkpoint",
    "slim_checkpoint",
]
