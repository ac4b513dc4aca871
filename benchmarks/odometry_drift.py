"""How far a checkpoint's dead reckoning drifts along its own benchmark episodes.

The policy drives fixed benchmark episodes (as ``guide eval`` does, deterministic); every step
records the base's true pose in the spawn frame and four estimates of it:

- ``prior``: the odometry prior as the checkpoint integrates it (``network.odometry_velocity``:
  the executed commands, or its velocity head);
- ``command`` / ``head`` / ``true velocity``: the planar velocity of the step (the command,
  the velocity head's estimate, the true body velocity) rotated by the prior's gyro heading and
  summed over the episode, as the prior does;
- ``anchors``: the goal anchor the actor receives (prior plus learned corrections), compared
  with the true goal in the body frame.

It prints the mean and final position error per estimate, over all episodes and split by
success. A wall stops the base but not the command; only an estimate that sees the stall
keeps up.

Example::

    python benchmarks/odometry_drift.py --checkpoint models/cpu-full.pt \
        --setting cluttered-easy --episodes 50 --seed 3
"""

from __future__ import annotations

import numpy as np
import torch

from guide.contracts import PROPRIO_SLICES
from recorded_episodes import Recorder, episode_parser, per_episode, run_recorded


class PoseRecorder(Recorder):
    """Keeps the prior's pose, the step's planar velocities and the goal, true and estimated."""

    def record(self, obs: dict[str, torch.Tensor], anchors: dict[str, torch.Tensor]) -> dict:
        n = self.env.num_envs
        return {
            "pose": self.policy.state["pose"][:n].clone(),
            "cmd": obs["prop_high"][:, -1, PROPRIO_SLICES["a_prev"]][:, :2].clone(),
            "vel": obs["vel_b"][:, :2].clone(),
            "vhat": anchors["vel"][:, :2].clone(),
            "spawn": obs["spawn_b"].clone(),
            "goal": obs["goal_b"][:, :2].clone(),
            "ghat": anchors["goal"][:, :2].clone(),
            "active": self.env.active.clone(),
            "episode": self.env.episode_index.clone(),
        }


def _true_pose(spawn_b: np.ndarray) -> np.ndarray:
    """Position in the spawn frame from the spawn's pose in the body frame (T, 3) -> (T, 2)."""
    psi = -spawn_b[:, 2]
    c, s = np.cos(psi), np.sin(psi)
    return -np.stack([c * spawn_b[:, 0] - s * spawn_b[:, 1], s * spawn_b[:, 0] + c * spawn_b[:, 1]], -1)


def _integrate(v: np.ndarray, psi: np.ndarray, dt: float) -> np.ndarray:
    c, s = np.cos(psi), np.sin(psi)
    d = np.stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1]], -1) * dt
    d[0] = 0.0  # the first step of an episode is its start
    return np.cumsum(d, 0)


def episode_errors(rows: list, dt: float) -> dict[int, dict[str, tuple[float, float]]]:
    """``{episode: {estimate: (mean error, final error)}}`` in metres."""
    out: dict[int, dict[str, tuple[float, float]]] = {}
    for e, ep in per_episode(rows):
        truth = _true_pose(ep["spawn"])
        psi = ep["pose"][:, 2]
        est = {
            "prior": ep["pose"][:, :2],
            "command": _integrate(ep["cmd"], psi, dt),
            "head": _integrate(ep["vhat"], psi, dt),
            "true velocity": _integrate(ep["vel"], psi, dt),
        }
        errs = {k: np.linalg.norm(p - truth, axis=-1) for k, p in est.items()}
        errs["anchors"] = np.linalg.norm(ep["ghat"] - ep["goal"], axis=-1)
        out[e] = {k: (float(v.mean()), float(v[-1])) for k, v in errs.items()}
    return out


def main(argv: list[str] | None = None) -> None:
    args = episode_parser(__doc__, episodes=50, layouts=5).parse_args(argv)

    def recording(policy, env, rows):
        if "pose" not in policy.state:
            raise SystemExit(f"{args.checkpoint} has no odometry prior (network.odometry_prior)")
        return PoseRecorder(policy, env, rows)

    metrics, log, rows, dt = run_recorded(args, recording, num_envs=50)
    errors = episode_errors(rows, dt)
    success = log["success"]
    print(f"{args.setting}: SR {metrics['sr']:.1f} %, {len(errors)} episodes (eval seed {args.seed})")
    print(f"{'estimate':15s} {'mean m':>7s} {'final m':>8s} {'final, successes':>17s} {'final, failures':>16s}")
    for name in ("prior", "command", "head", "true velocity", "anchors"):
        a = np.array([[*errors[e][name], success[e]] for e in sorted(errors)])
        ok = a[:, 2] > 0.5
        fin_s = a[ok, 1].mean() if ok.any() else float("nan")
        fin_f = a[~ok, 1].mean() if (~ok).any() else float("nan")
        print(f"{name:15s} {a[:, 0].mean():7.2f} {a[:, 1].mean():8.2f} {fin_s:17.2f} {fin_f:16.2f}")


if __name__ == "__main__":
    main()
