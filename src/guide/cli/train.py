"""``guide train``: train a GUIDE policy with recurrent Multi-Critic PPO.

::

    guide train --preset P [--variant V] [--num-envs N] [--iterations K] [--device D]
                [--seed S] [--out DIR] [--resume CKPT] [--force] [--<any.config.field> VALUE ...]

Every field of :class:`guide.config.rl.TrainConfig` can be overridden with its dotted, dashed
name (tyro), e.g. ``--ppo.learning-rate 3e-4`` or ``--env.curriculum.terrain-levels 4``.
``--resume`` continues a run from its checkpoint (its config unless ``--preset`` is given;
the iteration count, device and output options may change, the rest must match). Scale-out:
``torchrun --nproc-per-node 2 -m guide.cli.train --preset cpu-ppo`` (gloo on CPU, NCCL on CUDA;
a staged preset runs its stages in one process).

Run directories (:mod:`guide.workflows.rundir`): a run never writes into a folder that holds
another run. ``--resume <run>/last.pt`` (a run's latest checkpoint) continues that run in its
directory; ``--resume`` of an older checkpoint (``model_000005.pt``, an earlier stage's) or of
one outside a run directory (``models/cpu-full.pt``) writes a new run directory beside it or
under ``--out`` (the log says which). A named directory (``--out`` / ``--runner.run-name``)
that exists and is not empty is refused unless the run continues there or ``--force`` is
given (the earlier run's checkpoints, ``config.json`` and events are deleted first).

Exit codes (:mod:`guide.cli.errors`): 0 done; 2 bad input (unknown preset / field,
``--iterations`` < 1 or not above the resumed checkpoint's iteration, an unknown or absent
device, a corrupt or mismatching checkpoint, an occupied run directory), checked before
anything is written; 1 training stopped on a non-finite loss or the disk filled up; 130
interrupted by Ctrl-C / SIGTERM after saving the checkpoint (a second signal stops at once,
without one).
"""

from __future__ import annotations

import argparse
import logging
import sys

from guide.cli.errors import FAILURE, INTERRUPTED, OK
from guide.config.base import ConfigError, override, require_device, to_dict
from guide.config.rl import TRAIN_PRESETS, RunnerConfig, TrainConfig, get_train_config

log = logging.getLogger("guide.train")

_SHORTCUTS = {
    "num_envs": "runner.num_envs",
    "iterations": "runner.iterations",
    "device": "runner.device",
    "out": "runner.out",
}

_RUN_DIR_FLAGS = ("--out", "--runner.out", "--runner.run-name", "--runner.run_name")
"""Flags that name the run directory (else a resume picks it: guide.workflows.rundir)."""


def _pre_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="guide train", add_help=False)
    p.add_argument("--preset", help=f"training preset: {', '.join(TRAIN_PRESETS)}")
    p.add_argument("--variant", help="ablation variant (see guide.config.networks.VARIANTS)")
    p.add_argument("--num-envs", type=int, help="parallel envs per process (runner.num_envs)")
    p.add_argument("--iterations", type=int, help="iterations to reach (runner.iterations)")
    p.add_argument("--device", help="cpu, cuda, cuda:1 (runner.device)")
    p.add_argument("--seed", type=int, help="run seed")
    p.add_argument("--out", help="parent folder of run directories (runner.out)")
    p.add_argument("--resume", help="checkpoint to continue from (e.g. runs/<run>/last.pt)")
    p.add_argument(
        "--force",
        action="store_true",
        help="write into a run directory that holds another run, deleting that run's "
        "checkpoints, config.json and TensorBoard events first",
    )
    p.add_argument("-h", "--help", action="store_true")
    return p


def resolve_config(argv: list[str]) -> tuple[TrainConfig, argparse.Namespace]:
    """The run config from the command line (preset or checkpoint, shortcuts, tyro overrides).

    Raises ConfigError for an unknown preset / variant / field (listing the valid ones)."""
    known, rest = _pre_parser().parse_known_args(argv)
    if known.preset is not None:
        base = get_train_config(known.preset)
    elif known.resume is not None:
        from guide.rl.checkpoint import load_checkpoint
        from guide.workflows.factory import config_from_dict

        base = config_from_dict(load_checkpoint(known.resume)["config"])
        # the run directory is chosen anew (guide.workflows.rundir), not the checkpoint's
        default = RunnerConfig()
        base = override(base, {"runner.out": default.out, "runner.run_name": default.run_name})
    else:
        raise ConfigError(f"--preset is required; valid presets: {', '.join(TRAIN_PRESETS)}")
    updates = {dotted: getattr(known, k) for k, dotted in _SHORTCUTS.items()}
    updates["variant"] = known.variant
    updates["seed"] = known.seed
    base = override(base, {k: v for k, v in updates.items() if v is not None})
    if rest:
        import tyro

        # tyro reports an unknown field itself, with the closest valid names, and exits 2
        base = tyro.cli(TrainConfig, default=base, args=rest, prog="guide train")
    return base, known


def main(argv: list[str] | None = None) -> int:
    """Run ``guide train``; returns the exit status (module docstring)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    known, _ = _pre_parser().parse_known_args(argv)
    if known.help:
        print(_pre_parser().format_help())
        import tyro

        tyro.cli(TrainConfig, args=["--help"], prog="guide train")  # prints and exits
        return 0
    cfg, known = resolve_config(argv)
    require_device(cfg.runner.device)
    from guide.rl.checkpoint import check_config, load_checkpoint
    from guide.rl.distributed import init_distributed
    from guide.workflows.factory import set_torch_threads

    set_torch_threads(cfg)
    ctx, device = init_distributed(cfg.runner.device)
    if not ctx.is_main:
        logging.getLogger().setLevel(logging.WARNING)
    ckpt = None
    if known.resume:  # check before building anything: a mismatch names the differing fields
        ckpt = load_checkpoint(known.resume, device)
        check_config(ckpt["config"], to_dict(cfg), ignore=("runner", "preset"))
        _check_iterations(cfg, ckpt)
    plan = _plan_run_dir(cfg, known, argv, ctx)
    if ctx.is_main:
        log.info("%s", plan.note)
        plan.path.mkdir(parents=True, exist_ok=True)  # an unwritable --out fails before the build
    cfg = override(cfg, {"runner.out": str(plan.path.parent), "runner.run_name": plan.path.name})
    if tuple(cfg.stages) != ("ppo",):
        if ctx.enabled:
            raise ConfigError(f"the stages {cfg.stages} run in one process; use --stages ppo")
        return _run_stages(cfg, plan, device, ckpt)
    return _run_ppo(cfg, plan, ctx, device, ckpt, known.resume)


def _check_iterations(cfg: TrainConfig, ckpt) -> None:
    """A PPO run resumed at or beyond ``--iterations`` would train nothing: refuse it."""
    done = int(ckpt["iteration"])
    if tuple(cfg.stages) == ("ppo",) and done >= cfg.runner.iterations:
        raise ConfigError(
            f"the checkpoint is at iteration {done}; --iterations {cfg.runner.iterations} "
            f"leaves nothing to train (give more than {done})"
        )


def _plan_run_dir(cfg: TrainConfig, known: argparse.Namespace, argv: list[str], ctx):
    """The run directory (:func:`guide.workflows.rundir.plan_run_dir`), decided by rank 0
    and broadcast to the others (one name, rank 0's clock; a refusal on every rank)."""
    from guide.workflows.rundir import RunDirError, plan_run_dir

    plan, error = None, ""
    if ctx.is_main:
        explicit = any(a.split("=", 1)[0] in _RUN_DIR_FLAGS for a in argv)
        try:
            plan = plan_run_dir(cfg, known.resume, explicit, known.force)
        except RunDirError as err:
            error = str(err)
    if ctx.enabled:
        import torch.distributed as dist

        holder = [plan, error]
        dist.broadcast_object_list(holder, src=0)
        plan, error = holder
    if error:
        raise RunDirError(error)
    return plan


def _run_ppo(cfg: TrainConfig, plan, ctx, device, ckpt, resume: str | None) -> int:
    from guide.rl.runner import TrainingStopped
    from guide.workflows.factory import make_runner

    runner = make_runner(cfg, plan.path if ctx.is_main else None, ctx, device)
    if ckpt is not None:
        runner.load(ckpt, strict_config=False)
        log.info("resumed %s at iteration %d", resume, runner.iteration)
    log.info(
        "run directory: %s (%d env(s) x %d rank(s))", plan.path, cfg.runner.num_envs,
        ctx.world_size,
    )  # fmt: skip
    try:
        runner.learn()
    except TrainingStopped as err:
        log.error("%s", err)
        return FAILURE
    finally:
        runner.close()
        if ctx.enabled:
            import torch.distributed as dist

            dist.destroy_process_group()
    if runner.stop_requested:
        if ctx.is_main:
            log.warning(
                "interrupted at iteration %d; checkpoint %s (continue with --resume)",
                runner.iteration, runner.last_checkpoint,
            )  # fmt: skip
        return INTERRUPTED
    if ctx.is_main:
        log.info("done: %s (iteration %d)", runner.last_checkpoint, runner.iteration)
    return OK


def _run_stages(cfg: TrainConfig, plan, device, ckpt) -> int:
    """A multi-stage recipe (``guide.workflows.recipe``). A run that continues in its own
    directory resumes from its stage checkpoints; any other ``--resume`` checkpoint (an older
    one, a shipped model) gives the first stage its weights."""
    from guide.workflows.recipe import run_recipe

    result = run_recipe(
        cfg,
        plan.path,
        device,
        resume=plan.continues,
        init_weights=ckpt["model"] if ckpt is not None and not plan.continues else None,
    )
    log.info("run directory: %s; last checkpoint %s", plan.path, result.checkpoint)
    if result.stopped:
        log.warning("interrupted; continue with --resume %s", result.checkpoint)
        return INTERRUPTED
    return OK


if __name__ == "__main__":  # torchrun -m guide.cli.train: the errors as guide train's
    from guide.cli.errors import run_guarded

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    debug = "--debug" in sys.argv[1:]
    raise SystemExit(run_guarded("train", main, [a for a in sys.argv[1:] if a != "--debug"], debug))
