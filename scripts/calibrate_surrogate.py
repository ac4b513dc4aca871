"""Step responses of the MuJoCo trot controller beside the surrogate's; proposes surrogate ranges.

For each axis a step command (0 -> amplitude at t = 0.5 s, held 4 s) is sent to both backends
(noiseless surrogate with its mean parameters, and the MuJoCo backend), sampled at the policy
rate (10 Hz). Reported per backend and axis:

* ``t63``: time from the step to 63 % of the steady-state twist (first-order lag) [s];
* ``gain``: steady-state twist / command over the last 2 s [-];
* ``err``: mean |twist - command| over the last 2 s [m/s or rad/s];
* ``noise``: std of the 10 Hz twist samples over the last 2 s (gait oscillation) [m/s, rad/s];
* ``yaw_drift``: mean yaw rate under the pure vx step [rad/s];
* ``side_slip``: mean lateral speed under the pure vx step [m/s].

Then 20 s of smooth random commands within the env's limits (1.2 m/s, 0.6 m/s, 0.8 rad/s) on 4
envs: mean |1 s-average twist - 1 s-average command| per axis (``tracking``). Last, the joint
stream while trotting at 0.6 m/s: mean and std of q and std of dq per joint type (HipX, HipY,
Knee) over all legs (``joints``), and the gyro / gravity std.

The proposal widens the surrogate's randomization (lag_tau, gain_error, bias, twist noise) so the
MuJoCo figures fall inside. Run::

    OMP_NUM_THREADS=1 .venv/bin/python scripts/calibrate_surrogate.py [--json FILE]
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from guide.config.robot import LocomotionConfig
from guide.robot.mujoco_backend import MujocoLocomotion
from guide.robot.surrogate import SurrogateLocomotion

STEPS = (("vx", 0, 0.8), ("vx", 0, -0.5), ("vy", 1, 0.4), ("wz", 2, 0.6))
"""(name, axis, amplitude) of each step test."""
T_STEP, T_HOLD, DT = 0.5, 4.0, 0.1


def _twist(step) -> torch.Tensor:
    return torch.cat((step.lin_vel_b[:, :2], step.ang_vel_b[:, 2:3]), dim=-1)


def responses(backend) -> dict[str, dict[str, float]]:
    n = len(STEPS)
    total = int(round((T_STEP + T_HOLD) / DT))
    cmd = torch.zeros(n, 3)
    for i, (_, axis, amp) in enumerate(STEPS):
        cmd[i, axis] = amp
    t, rec = torch.zeros(n), []
    for k in range(total):
        c = cmd if k * DT >= T_STEP else torch.zeros(n, 3)
        rec.append(_twist(backend.step(c, t)).numpy())
        t = t + DT
    tw = np.stack(rec)  # (T, n, 3), sample k is the twist at (k + 1) * DT
    times = (np.arange(total) + 1) * DT - T_STEP
    last = times > T_HOLD - 2.0
    out = {}
    for i, (name, axis, amp) in enumerate(STEPS):
        y = tw[:, i, axis]
        ss = float(y[last].mean())
        after = times > 0
        ty, yy = times[after], y[after] / (ss if abs(ss) > 1e-6 else 1.0)
        idx = int(np.argmax(yy >= 0.632)) if np.any(yy >= 0.632) else len(yy) - 1
        if idx > 0:  # linear interpolation between samples
            t63 = ty[idx - 1] + (0.632 - yy[idx - 1]) / (yy[idx] - yy[idx - 1]) * DT
        else:  # reached within the first sample: interpolate from the step at t = 0
            t63 = 0.632 / max(yy[0], 1e-6) * ty[0]
        out[f"{name}{amp:+.1f}"] = {
            "t63": float(t63),
            "gain": ss / amp,
            "err": float(np.abs(y[last] - amp).mean()),
            "noise": float(y[last].std()),
            "yaw_drift": float(tw[last, i, 2].mean()) if axis == 0 else float("nan"),
            "side_slip": float(np.abs(tw[last, i, 1]).mean()) if axis == 0 else float("nan"),
        }
    return out


def tracking(backend, seconds: float = 20.0, n: int = 4) -> list[float]:
    """Mean |1 s-average twist - 1 s-average command| per axis under smooth random commands."""
    gen = torch.Generator().manual_seed(11)
    lim = torch.tensor([1.2, 0.6, 0.8])
    steps = int(round(seconds / DT))
    c, tgt, t, tw, cm = torch.zeros(n, 3), torch.zeros(n, 3), torch.zeros(n), [], []
    for k in range(steps):
        if k % 20 == 0:
            tgt = (2 * torch.rand(n, 3, generator=gen) - 1) * lim
        c = c + (tgt - c) * DT / 0.5
        tw.append(_twist(backend.step(c, t)))
        cm.append(c.clone())
        t = t + DT
    tw_w = torch.stack(tw)[20:].reshape(-1, 10, n, 3).mean(1)
    cm_w = torch.stack(cm)[20:].reshape(-1, 10, n, 3).mean(1)
    return [round(float(x), 4) for x in (tw_w - cm_w).abs().mean(dim=(0, 1))]


def joint_stats(backend, n: int = 2) -> dict[str, list[float]]:
    """Frame statistics while trotting at 0.6 m/s (after 2 s), per joint type / axis."""
    from guide.robot.backend import PROPRIO_SLICES as SL

    cmd, t, frames = torch.tensor([[0.6, 0.0, 0.0]] * n), torch.zeros(n), []
    for k in range(50):
        f = backend.step(cmd, t).frames
        if k >= 20:
            frames.append(f)
        t = t + DT
    f = torch.cat(frames, dim=1)  # (n, T, 46)
    q = f[..., SL["q"]].reshape(n, -1, 4, 3)
    dq = f[..., SL["dq"]].reshape(n, -1, 4, 3)

    def r(x: torch.Tensor) -> list[float]:
        return [round(float(v), 3) for v in x]

    return {
        "q_mean": r(q.mean(dim=(0, 1, 2))),
        "q_std": r(q.std(dim=1).mean(dim=(0, 1))),
        "dq_std": r(dq.std(dim=1).mean(dim=(0, 1))),
        "gyro_std": r(f[..., SL["ang_vel_b"]].std(dim=1).mean(0)),
        "gravity_std": r(f[..., SL["gravity_b"]].std(dim=1).mean(0)),
    }


def propose(mj: dict, sur_cfg: LocomotionConfig) -> dict[str, object]:
    t63 = [v["t63"] for v in mj.values()]
    gains = [v["gain"] for v in mj.values()]
    drift = [abs(v["yaw_drift"]) for v in mj.values() if not np.isnan(v["yaw_drift"])]
    slip = [v["side_slip"] for v in mj.values() if not np.isnan(v["side_slip"])]
    lin_noise = [v["noise"] for k, v in mj.items() if not k.startswith("wz")]
    yaw_noise = [v["noise"] for k, v in mj.items() if k.startswith("wz")]
    lo, hi = sur_cfg.lag_tau
    return {
        "lag_tau": (round(min(lo, 0.9 * min(t63)), 3), round(max(hi, 1.1 * max(t63)), 3)),
        "gain_error": round(max(sur_cfg.gain_error, 1.1 * max(abs(g - 1) for g in gains)), 3),
        "bias_yaw": round(max(sur_cfg.bias_yaw, 1.1 * max(drift)), 3),
        "bias_lin": round(max(sur_cfg.bias_lin, 1.1 * max(slip)), 3),
        "twist_noise_lin": round(max(sur_cfg.twist_noise_lin, max(lin_noise)), 3),
        "twist_noise_yaw": round(max(sur_cfg.twist_noise_yaw, max(yaw_noise)), 3),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)
    n = len(STEPS)
    sur_cfg = LocomotionConfig()
    sur = SurrogateLocomotion(sur_cfg.noiseless(), n, "cpu", 0, None)
    sur.reset(torch.arange(n), torch.zeros(n, 3))
    res = {"surrogate": responses(sur), "mujoco": responses(MujocoLocomotion(None, n, "cpu", 0))}
    sur4 = SurrogateLocomotion(sur_cfg, 4, "cpu", 0, None)  # randomized, as in training
    sur4.reset(torch.arange(4), torch.zeros(4, 3))
    res["tracking"] = {
        "surrogate": tracking(sur4),
        "mujoco": tracking(MujocoLocomotion(None, 4, "cpu", 0)),
    }
    sur2 = SurrogateLocomotion(sur_cfg, 2, "cpu", 0, None)
    sur2.reset(torch.arange(2), torch.zeros(2, 3))
    res["joints"] = {
        "surrogate": joint_stats(sur2),
        "mujoco": joint_stats(MujocoLocomotion(None, 2, "cpu", 0)),
    }
    res["proposal"] = propose(res["mujoco"], sur_cfg)
    res["surrogate_defaults"] = {k: getattr(sur_cfg, k) for k in res["proposal"]}
    hdr = "| step | backend | t63 [s] | gain | err | noise | yaw drift [rad/s] | side slip [m/s] |"
    print(hdr)
    print("|" + "---|" * 8)
    for key in res["mujoco"]:
        for b in ("surrogate", "mujoco"):
            v = res[b][key]
            print(
                f"| {key} | {b} | {v['t63']:.3f} | {v['gain']:.3f} | {v['err']:.3f} | "
                f"{v['noise']:.3f} | {v['yaw_drift']:.3f} | {v['side_slip']:.3f} |"
            )
    print("\nrandom smooth commands, mean |1 s-avg twist - cmd| [vx, vy, wz]:")
    for b, v in res["tracking"].items():
        print(f"  {b}: {v}")
    print("\ntrotting at 0.6 m/s: per joint type (HipX, HipY, Knee) / axis (x, y, z)")
    for b, v in res["joints"].items():
        print(f"  {b}: " + "  ".join(f"{k} {x}" for k, x in v.items()))
    print("\nproposed LocomotionConfig (surrogate) fields:")
    for k, v in res["proposal"].items():
        print(f"  {k}: {res['surrogate_defaults'][k]} -> {v}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=2)


if __name__ == "__main__":
    main()
