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
    print("\nproposed LocomotionConfig (surrogate) fields:")
    for k, v in res["proposal"].items():
        print(f"  {k}: {res['surrogate_defaults'][k]} -> {v}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=2)


if __name__ == "__main__":
    main()
