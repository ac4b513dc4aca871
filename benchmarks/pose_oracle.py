"""What the dead reckoning costs a checkpoint: SR with its odometry prior partly replaced by the
truth, along its own benchmark episodes.

The policy drives fixed benchmark episodes (as ``guide eval`` does, deterministic); after every
step the prior's pose in the recurrent state (``[x, y, psi]`` in the spawn frame, what the next
step integrates from) is overwritten as ``--pose`` says, and the learned corrections are added
as always:

- ``prior``: nothing overwritten (the checkpoint as it is);
- ``exact``: the whole pose set to the true one;
- ``heading``: only the heading set to the true one (the position integrates on from there);
- ``calibrated``: the heading corrected by a per-episode estimate of the gyro's yaw bias, the
  true bias (the surrogate's ``gyro_bias``) plus ``N(0, --calibration-std)``, as a standstill
  calibration of the IMU before the episode would give it (for a checkpoint without
  ``network.odometry_gyro_bias``, which does that calibration in the network).

It prints SR, CR, AT and the target MTE. The gap between ``prior`` and the others is what a
better pose estimate is worth to this actor, without retraining it.

Example::

    python benchmarks/pose_oracle.py --checkpoint models/cpu-full.pt --setting maze-hard \
        --episodes 200 --layouts 20 --seed 5 --pose heading
"""

from __future__ import annotations

import torch

from recorded_episodes import episode_parser, run_recorded

MODES = ("prior", "exact", "heading", "calibrated")


def true_pose(spawn_b: torch.Tensor) -> torch.Tensor:
    """``(N, 3)`` base pose ``[x, y, psi]`` in the spawn frame from the spawn anchor's ground
    truth ``spawn_b (N, 3)`` (the spawn in the body frame; the inverse of
    ``guide.networks.odometry.anchors_from_pose``)."""
    psi = -spawn_b[:, 2]
    c, s = torch.cos(psi), torch.sin(psi)
    x = -(c * spawn_b[:, 0] - s * spawn_b[:, 1])
    y = -(s * spawn_b[:, 0] + c * spawn_b[:, 1])
    return torch.stack([x, y, psi], -1)


class PoseOverride:
    """Wraps a :class:`guide.eval.controllers.PolicyController`; overwrites the prior's pose
    in its state after every step as ``mode`` says (module docstring)."""

    def __init__(self, policy, env, mode: str, calibration_std: float, seed: int) -> None:
        if "pose" not in policy.state:
            raise SystemExit("the checkpoint has no odometry prior (network.odometry_prior)")
        if mode == "calibrated" and not hasattr(env.locomotion, "gyro_bias"):
            raise SystemExit("--pose calibrated needs a backend with a gyro bias (surrogate)")
        if mode == "calibrated" and policy.state["pose"].shape[-1] == 4:
            raise SystemExit("the checkpoint calibrates the gyro bias itself "
                             "(network.odometry_gyro_bias): --pose prior is its calibrated run")
        self.policy, self.env, self.mode, self.std = policy, env, mode, calibration_std
        self.gen = torch.Generator().manual_seed(seed)
        self.err = self._draw(env.num_envs)

    def _draw(self, k: int) -> torch.Tensor:
        return self.std * torch.randn(k, generator=self.gen)

    def reset(self, done: torch.Tensor) -> None:
        self.policy.reset(done)
        k = int(done.sum())
        if k:
            self.err[done.cpu()] = self._draw(k)

    def act(self, obs: dict[str, torch.Tensor]):
        n = self.env.num_envs
        fresh = self.policy.state["fresh"][:n] > 0.5
        out = self.policy.act(obs)
        if self.mode == "prior":
            return out
        pose = self.policy.state["pose"].clone()
        truth = true_pose(obs["spawn_b"])
        if self.mode == "exact":
            pose[:n, :3] = truth
        elif self.mode == "heading":
            pose[:n, 2] = truth[:, 2]
        else:  # calibrated: the bias the prior integrated over this step, taken out
            bias = self.env.locomotion.gyro_bias[:, 2] + self.err.to(pose.device)
            pose[:n, 2] -= (~fresh) * bias * self.env.step_dt  # a fresh pose is zero
        self.policy.state = {**self.policy.state, "pose": pose}
        return out


def main(argv: list[str] | None = None) -> None:
    p = episode_parser(__doc__, episodes=200, layouts=20)
    p.add_argument("--pose", choices=MODES, default="prior")
    p.add_argument("--calibration-std", type=float, default=0.0,
                   help="std of the gyro-bias estimate's error [rad/s] (--pose calibrated)")  # fmt: skip
    args = p.parse_args(argv)

    def wrap(policy, env, rows):
        return PoseOverride(policy, env, args.pose, args.calibration_std, args.seed)

    m, _, _, _ = run_recorded(args, wrap, num_envs=100)
    print(
        f"{args.setting} --pose {args.pose}"
        + (f" (calibration std {args.calibration_std} rad/s)" if args.pose == "calibrated" else "")
        + f": SR {m['sr']:.1f} %, CR {m['cr']:.1f} %, AT {m['at_s']:.1f} s,"
        f" target MTE {m['mte_target_m']:.3f} m ({args.episodes} episodes, eval seed {args.seed})"
    )


if __name__ == "__main__":
    main()
