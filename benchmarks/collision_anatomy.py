"""Where and how a checkpoint collides along its own benchmark episodes, and what a teacher
would make of the same episodes after the first contact.

The policy drives fixed benchmark episodes (as ``guide eval`` does, deterministic). Every step
records whether the base is in contact (``NavEnv.last_collided``, what CR counts), its true
distance to the goal and its heading. It prints SR and CR (split by success), when and where
the first contact of each collided episode comes (time, distance to the goal, share of the
route done, yaw rate over the second before it) and how long the episodes stay in contact.

``--handover first`` gives the privileged field teacher (``guide.envs.teachers.FieldTeacher``)
the wheel from an episode's first contact on; ``--handover pulse`` for 2 s after every contact.
The SR then says how many failures are the student's way out of a contact rather than the
contact itself (CR is the same up to the first contact by construction).

Example::

    python benchmarks/collision_anatomy.py --checkpoint models/cpu-full.pt \
        --setting cluttered-easy --episodes 100 --layouts 10 --seed 3 --handover first
"""

from __future__ import annotations

import numpy as np
import torch

from guide.envs.teachers import FieldTeacher
from recorded_episodes import episode_parser, per_episode, run_recorded

PULSE_STEPS = 20
"""``--handover pulse``: teacher steps after each contact (2 s at 10 Hz)."""


class Recorder:
    """Wraps a policy controller; records each step's contact, goal distance and heading and,
    with ``handover``, executes the field teacher's action instead of the policy's."""

    def __init__(self, policy, env, rows: list, handover: str) -> None:
        self.policy, self.env, self.rows, self.handover = policy, env, rows, handover
        self.teacher = FieldTeacher(env) if handover != "none" else None
        self.hold = torch.zeros(env.num_envs, dtype=torch.long, device=env.device)

    def reset(self, done: torch.Tensor) -> None:
        self.policy.reset(done)
        self.hold = torch.where(done, torch.zeros_like(self.hold), self.hold)
        if self.teacher is not None:
            self.teacher.reset(done)

    def act(self, obs: dict[str, torch.Tensor]):
        env = self.env
        action, anchors = self.policy.act(obs)
        contact = env.last_collided.clone()
        xy = env.world.to_tile(env.tile, env.base_pos_w[:, :2])
        self.rows.append({
            "contact": contact,
            "d_goal": torch.linalg.vector_norm(env.goal_l[:, :2] - xy, dim=-1),
            "yaw": env.base_yaw.clone(),
            "active": env.active.clone(),
            "episode": env.episode_index.clone(),
        })  # fmt: skip
        if self.teacher is None:
            return action, anchors
        label = self.teacher()
        if self.handover == "first":  # from the first contact to the episode's end
            self.hold = torch.where(contact, torch.full_like(self.hold, 10**9), self.hold)
        else:
            self.hold = torch.where(contact, torch.full_like(self.hold, PULSE_STEPS), self.hold)
        use = self.hold > 0
        self.hold = (self.hold - 1).clamp(min=0)
        return torch.where(use[:, None], label, action), anchors


def episodes(rows: list, dt: float) -> dict[int, dict[str, np.ndarray]]:
    """``{episode: {contact, d_goal, yaw_rate}}`` per-step arrays of each recorded episode."""
    return {
        e: {
            "contact": ep["contact"],
            "d_goal": ep["d_goal"],
            "yaw_rate": np.abs(np.gradient(np.unwrap(ep["yaw"]), dt)),
        }
        for e, ep in per_episode(rows)
    }


def first_contacts(eps: dict[int, dict[str, np.ndarray]], dt: float) -> np.ndarray:
    """``(M, 5)`` per collided episode: first-contact time [s], distance to the goal [m],
    share of the start distance covered, mean |yaw rate| over the second before [rad/s],
    steps in contact in the whole episode."""
    rows = []
    for ep in eps.values():
        c = ep["contact"]
        if not c.any():
            continue
        k = int(np.argmax(c))
        before = ep["yaw_rate"][max(0, k - int(round(1.0 / dt))) : k + 1].mean()
        d0 = max(float(ep["d_goal"][0]), 1e-6)
        rows.append((k * dt, ep["d_goal"][k], 1.0 - ep["d_goal"][k] / d0, before, c.sum()))
    return np.array(rows, dtype=float).reshape(-1, 5)


def _q(a: np.ndarray) -> str:
    return " / ".join(f"{v:.2f}" for v in np.quantile(a, (0.1, 0.5, 0.9))) if a.size else "--"


def main(argv: list[str] | None = None) -> None:
    p = episode_parser(__doc__, episodes=100, layouts=10)
    p.add_argument("--handover", choices=("none", "first", "pulse"), default="none")
    args = p.parse_args(argv)

    def recording(policy, env, rows):
        return Recorder(policy, env, rows, args.handover)

    metrics, log, rows, dt = run_recorded(args, recording, num_envs=100)
    eps = episodes(rows, dt)
    ok, hit = log["success"].astype(bool), log["collided"].astype(bool)
    print(f"{args.setting} (eval seed {args.seed}, handover {args.handover}): "
          f"SR {metrics['sr']:.1f} %, CR {metrics['cr']:.1f} %; CR of the successes "
          f"{100 * hit[ok].mean() if ok.any() else float('nan'):.0f} %, of the failures "
          f"{100 * hit[~ok].mean() if (~ok).any() else float('nan'):.0f} %")  # fmt: skip
    f = first_contacts(eps, dt)
    print(f"first contact of the {len(f)} collided episodes (10th / 50th / 90th percentile):")
    print(
        f"  time s {_q(f[:, 0])}; distance to the goal m {_q(f[:, 1])} "
        f"(within 0.6 m: {100 * (f[:, 1] < 0.6).mean() if len(f) else 0:.0f} %)"
    )
    print(f"  share of the start distance covered {_q(f[:, 2])}")
    print(
        f"  |yaw rate| over the second before rad/s {_q(f[:, 3])} "
        f"(turning > 0.3 rad/s: {100 * (f[:, 3] > 0.3).mean() if len(f) else 0:.0f} %)"
    )
    print(f"  steps in contact per collided episode {_q(f[:, 4])}")


if __name__ == "__main__":
    main()
