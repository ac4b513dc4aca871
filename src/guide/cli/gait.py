"""``guide gait``: walk the Lite3 surrogate and plot joint angles, contacts and base velocity.

    guide gait --out gait.png [--seconds 4] [--vx 0.8] [--vy 0] [--wz 0] [--stand 0.5] [--seed 0]

The robot stands for ``--stand`` seconds, then walks under the constant command. The figure shows
the HipY and knee angles of every leg (measured, with encoder noise), the contact schedule as a
gait diagram (a trot: diagonal pairs FL+HR / FR+HL alternate), and the measured body velocity
against the command. It is for eyeballing the gait; ``--noiseless`` drops every sensor noise and
randomization. The flags are the fields of :class:`Args` (tyro, ``guide gait --help``).
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
import torch
import tyro

from guide.config.base import ConfigError
from guide.config.robot import LocomotionConfig
from guide.robot.backend import PROPRIO_SLICES
from guide.robot.lite3 import COMMAND_LIMITS, LEG_NAMES
from guide.robot.surrogate import SurrogateLocomotion

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class Args:
    """Walk the Lite3 surrogate and plot joint angles, contacts and base velocity."""

    out: str
    """PNG file to write."""
    seconds: float = 4.0
    """Walking time after --stand [s, > 0]."""
    stand: float = 0.5
    """Standing time first [s, >= 0]."""
    vx: float = 0.8
    """Forward command [m/s]."""
    vy: float = 0.0
    """Lateral command [m/s]."""
    wz: float = 0.0
    """Yaw-rate command [rad/s]."""
    seed: int = 0
    """Seed of the surrogate's randomization."""
    noiseless: bool = False
    """No sensor noise and no randomization."""

    def check(self) -> None:
        """Raise ConfigError for a bad value or combination (run after tyro, whose own
        rendering of a ``__post_init__`` error would not be the one-line message)."""
        for value, limit, name in zip(self.command, COMMAND_LIMITS, ("vx", "vy", "wz")):
            if abs(value) > limit:
                raise ConfigError(f"--{name} {value} is outside the Lite3 range +-{limit}")
        if not self.seconds > 0 or not self.stand >= 0:
            raise ConfigError(
                f"--seconds must be > 0 and --stand >= 0 [s], got {self.seconds}, {self.stand}"
            )

    @property
    def command(self) -> tuple[float, float, float]:
        """``(vx, vy, wz)`` [m/s, m/s, rad/s]."""
        return (self.vx, self.vy, self.wz)


def parse(argv: list[str] | None = None) -> Args:
    """``guide gait``'s arguments; tyro exits 2 on a malformed command line (0 on --help), a
    command outside the Lite3 range raises ConfigError."""
    args = tyro.cli(Args, args=argv, prog="guide gait")
    args.check()
    return args


def simulate_gait(
    seconds: float,
    cmd: tuple[float, float, float],
    stand: float = 0.5,
    seed: int = 0,
    cfg: LocomotionConfig | None = None,
) -> dict[str, np.ndarray]:
    """Roll one surrogate env: ``stand`` s of zero command, then ``seconds`` s of ``cmd``.

    Returns arrays over the 200 Hz sub-steps: ``t (S,)`` [s], ``q (S, 12)`` [rad] (measured),
    ``contacts (S, 4)`` bool (FL, FR, HL, HR), ``cmd (S, 3)`` and ``vel (S, 3)`` = measured-twist
    ``[vx, vy, wz]`` at the end of each policy step repeated over its sub-steps (m/s, rad/s).
    """
    if seconds <= 0 or stand < 0:
        raise ValueError(f"seconds must be > 0 and stand >= 0, got {seconds}, {stand}")
    loco = SurrogateLocomotion(cfg, 1, "cpu", seed)
    step_s = loco.dt * loco.substeps
    n_stand, n_walk = round(stand / step_s), max(1, round(seconds / step_s))
    t_ep = torch.zeros(1)
    qs, contacts, cmds, vels, ts = [], [], [], [], []
    walk = torch.tensor([cmd], dtype=torch.float32)
    for k in range(n_stand + n_walk):
        c = walk if k >= n_stand else torch.zeros(1, 3)
        out = loco.step(c, t_ep)
        t_ep = t_ep + step_s
        f = out.frames[0]
        ts.append(f[:, 0])
        qs.append(f[:, PROPRIO_SLICES["q"]])
        contacts.append(loco.last_plan.contacts[0])  # every sub-step's contact schedule
        cmds.append(c[0].expand(loco.substeps, 3))
        twist = torch.cat([out.lin_vel_b[0, :2], out.ang_vel_b[0, 2:]])
        vels.append(twist.expand(loco.substeps, 3))
    cat = lambda z: torch.cat(z).numpy()  # noqa: E731
    return {
        "t": cat(ts),
        "q": cat(qs),
        "contacts": cat(contacts),
        "cmd": cat(cmds),
        "vel": cat(vels),
    }


def save_gait_png(data: dict[str, np.ndarray], path: str, title: str = "") -> None:
    """Write the three-panel figure (joint angles, gait diagram, body velocity) to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = data["t"]
    fig, axes = plt.subplots(4, 1, figsize=(10, 10), dpi=110, sharex=True)
    colors = ["tab:blue", "tab:orange", "tab:green", "tab:red"]
    for leg, name in enumerate(LEG_NAMES):
        axes[0].plot(t, data["q"][:, 3 * leg + 1], color=colors[leg], label=f"{name} HipY")
        axes[1].plot(t, data["q"][:, 3 * leg + 2], color=colors[leg], label=f"{name} Knee")
    axes[0].set_ylabel("HipY [rad]")
    axes[1].set_ylabel("Knee [rad]")
    for ax in axes[:2]:
        ax.legend(loc="upper right", fontsize=7, ncol=4)
    contacts = data["contacts"]
    for leg in range(len(LEG_NAMES)):
        on = contacts[:, leg].astype(float)
        axes[2].fill_between(t, leg - 0.4 * on, leg + 0.4 * on, step="mid", color=colors[leg])
    axes[2].set_yticks(range(4), LEG_NAMES)
    axes[2].invert_yaxis()
    axes[2].set_ylabel("stance")
    labels = ["vx [m/s]", "vy [m/s]", "wz [rad/s]"]
    vel_colors = ["tab:blue", "tab:orange", "tab:green"]
    for i in range(3):
        axes[3].plot(t, data["vel"][:, i], color=vel_colors[i], label=f"measured {labels[i]}")
        axes[3].plot(
            t, data["cmd"][:, i], "--", color=vel_colors[i], lw=1, label=f"cmd {labels[i]}"
        )
    axes[3].set_ylabel("body twist")
    axes[3].set_xlabel("episode time [s]")
    axes[3].legend(loc="lower right", fontsize=7, ncol=3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """Run ``guide gait``; returns the exit status."""
    args = parse(argv)
    cfg = LocomotionConfig().noiseless() if args.noiseless else LocomotionConfig()
    data = simulate_gait(args.seconds, args.command, args.stand, args.seed, cfg)
    title = f"Lite3 surrogate trot, cmd vx {args.vx:g} vy {args.vy:g} wz {args.wz:g}"
    save_gait_png(data, args.out, title)
    walking = data["t"] > args.stand + 1.0
    mean = data["vel"][walking].mean(0) if walking.any() else data["vel"].mean(0)
    log.info("wrote %s; mean measured twist after 1 s of walking: %s", args.out, np.round(mean, 3))
    return 0
