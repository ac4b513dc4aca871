"""Which part of a checkpoint's velocity estimate is off, along its own benchmark episodes.

The policy drives fixed benchmark episodes (as ``guide eval`` does, deterministic); every
active step records the velocity anchor's truth (the base's linear velocity in the body
frame at the observation) and the velocity head's estimate, and the base height before and
after the step. It prints the 3-D error (the benchmark's velocity MTE) and its planar part,
the mean absolute error per axis, and how the vertical velocity behaves at the policy's rate:
its step-to-step autocorrelation, its correlation with the mean vertical velocity over the
step (the height change over one policy period) and with the estimate. Run it once per
``--backend`` on the same episodes to see what physics changes.

It also asks whether the information is there: a linear read-out (ridge regression) of the
velocity from the proprio GRU's output ``z_p``, the velocity head's input, fitted on the
even-numbered episodes and scored on the odd ones. A read-out far better than the head means
the head, not the encoder, is what misses (``estimator.fit=velocity-head`` refits it alone).

Example::

    python benchmarks/velocity_anatomy.py --checkpoint models/cpu-full.pt \\
        --setting cluttered-easy --episodes 50 --layouts 10 --seed 1 --backend mujoco
"""

from __future__ import annotations

import numpy as np
import torch

from guide.contracts import ANCHOR_KEYS
from recorded_episodes import Recorder, episode_parser, run_recorded


class VelocityRecorder(Recorder):
    """Keeps the velocity of each step, true and estimated, and the base height before it."""

    def record(self, obs: dict[str, torch.Tensor], anchors: dict[str, torch.Tensor]) -> dict:
        if "vel" not in anchors:
            raise SystemExit("this checkpoint has no velocity head")
        return {
            "vel": obs[ANCHOR_KEYS["vel"]][:, :3].clone(),
            "vhat": anchors["vel"][:, :3].clone(),
            "z": self.env.base_pos_w[:, 2].clone(),
            "z_p": self.policy.state["h_prop"][: self.env.num_envs].clone(),  # this step's
            "active": self.env.active.clone(),
            "episode": self.env.episode_index.clone(),
        }


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.corrcoef(a, b)[0, 1]) if a.size > 2 else float("nan")


def anatomy(rows: list, dt: float) -> dict[str, float]:
    """The figures above over every active step (pairs of consecutive steps of one episode
    for the autocorrelation and the step's mean vertical velocity)."""
    r = {k: torch.stack([row[k] for row in rows]).cpu().numpy() for k in rows[0]}
    act = r["active"] & (r["episode"] >= 0)
    err = r["vhat"] - r["vel"]
    # consecutive steps t, t+1 of the same episode, both active
    pair = act[:-1] & act[1:] & (r["episode"][:-1] == r["episode"][1:])
    vz, vz_next = r["vel"][:-1, :, 2][pair], r["vel"][1:, :, 2][pair]
    dz = ((r["z"][1:] - r["z"][:-1]) / dt)[pair]  # mean vertical velocity over step t
    return {
        "steps": int(act.sum()),
        "error_3d": float(np.linalg.norm(err, axis=-1)[act].mean()),
        "error_planar": float(np.linalg.norm(err[..., :2], axis=-1)[act].mean()),
        **{f"abs_error_{a}": float(np.abs(err[..., i])[act].mean()) for i, a in enumerate("xyz")},
        "std_vz": float(r["vel"][..., 2][act].std()),
        "corr_vz_previous_step": _corr(vz, vz_next),
        "corr_vz_step_mean": _corr(vz, dz),
        "corr_estimate_vz": _corr(r["vhat"][..., 2][act], r["vel"][..., 2][act]),
    }


def linear_readout(rows: list, ridge: float = 1.0) -> dict[str, float]:
    """3-D error [m/s] of a ridge read-out of the true velocity from ``z_p`` (and a bias),
    fitted on the active steps of even-numbered episodes, scored on the odd ones, beside
    the velocity head's on the same held-out steps."""
    r = {k: torch.stack([row[k] for row in rows]).cpu().double() for k in ("z_p", "vel", "vhat")}
    ep = torch.stack([row["episode"] for row in rows]).cpu()
    act = torch.stack([row["active"] for row in rows]).cpu() & (ep >= 0)
    x = torch.cat([r["z_p"], torch.ones_like(r["z_p"][..., :1])], -1)
    fit, held = act & (ep % 2 == 0), act & (ep % 2 == 1)
    if not fit.any() or not held.any():
        return {"readout_error_3d": float("nan"), "head_error_3d_held_out": float("nan")}
    xf = x[fit]
    w = torch.linalg.solve(xf.T @ xf + ridge * torch.eye(x.shape[-1], dtype=x.dtype),
                           xf.T @ r["vel"][fit])  # fmt: skip

    def err(pred: torch.Tensor) -> float:
        return float((pred - r["vel"][held]).norm(dim=-1).mean())

    return {"readout_error_3d": err(x[held] @ w), "head_error_3d_held_out": err(r["vhat"][held])}


def main(argv: list[str] | None = None) -> None:
    args = episode_parser(__doc__, episodes=50, layouts=10).parse_args(argv)
    metrics, _, rows, dt = run_recorded(args, VelocityRecorder, num_envs=50)
    a = anatomy(rows, dt)
    backend = args.backend or "the checkpoint's backend"
    print(f"{args.setting} on {backend} (eval seed {args.seed}): SR {metrics['sr']:.1f} %, "
          f"{a['steps']} active steps")  # fmt: skip
    print(f"velocity error, 3-D / planar m/s      {a['error_3d']:.3f} / {a['error_planar']:.3f}")
    print("mean abs. error vx / vy / vz m/s      "
          + " / ".join(f"{a[f'abs_error_{x}']:.3f}" for x in "xyz"))  # fmt: skip
    print(f"std of the true vz m/s                {a['std_vz']:.3f}")
    print(f"corr. true vz, the step before's      {a['corr_vz_previous_step']:+.2f}")
    print(f"corr. true vz, the step's mean vz     {a['corr_vz_step_mean']:+.2f}")
    print(f"corr. estimated vz, true vz           {a['corr_estimate_vz']:+.2f}")
    ro = linear_readout(rows)
    print(f"held-out episodes: linear read-out of z_p / the head, 3-D m/s  "
          f"{ro['readout_error_3d']:.3f} / {ro['head_error_3d_held_out']:.3f}")  # fmt: skip


if __name__ == "__main__":
    main()
