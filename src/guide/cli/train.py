"""``guide train``: train a GUIDE policy with recurrent Multi-Critic PPO.

::

    guide train --preset P [--variant V] [--num-envs N] [--iterations K] [--device D]
                [--seed S] [--out DIR] [--resume CKPT] [--<any.config.field> VALUE ...]

Every field of :class:`guide.config.rl.TrainConfig` can be overridden with its dotted, dashed
name (tyro), e.g. ``--ppo.learning-rate 3e-4`` or ``--env.curriculum.terrain-levels 4``.
``--resume`` continues a run from its checkpoint (its config unless ``--preset`` is given;
the iteration count, device and output options may change, the rest must match). Scale-out:
``torchrun --nproc-per-node 2 -m guide.cli.train --preset cpu`` (gloo on CPU, NCCL on CUDA).
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

import torch

from guide.config.base import ConfigError, override, to_dict
from guide.config.rl import TRAIN_PRESETS, TrainConfig, get_train_config

log = logging.getLogger("guide.train")

_SHORTCUTS = {
    "num_envs": "runner.num_envs",
    "iterations": "runner.iterations",
    "device": "runner.device",
    "out": "runner.out",
}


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
    argv = list(sys.argv[1:] if argv is None else argv)
    known, _ = _pre_parser().parse_known_args(argv)
    if known.help:
        print(_pre_parser().format_help())
        import tyro

        tyro.cli(TrainConfig, args=["--help"], prog="guide train")  # prints and exits
        return 0
    cfg, known = resolve_config(argv)
    from guide.rl.checkpoint import check_config, load_checkpoint
    from guide.rl.distributed import init_distributed
    from guide.rl.runner import TrainingStopped
    from guide.workflows.factory import default_run_dir, make_runner

    if cfg.runner.torch_threads > 0:
        torch.set_num_threads(cfg.runner.torch_threads)
    ctx, device = init_distributed(cfg.runner.device)
    if not ctx.is_main:
        logging.getLogger().setLevel(logging.WARNING)
    if known.resume and known.out is None and not cfg.runner.run_name:
        run_dir = Path(known.resume).resolve().parent  # continue in the run's own folder
    else:
        run_dir = default_run_dir(cfg)
    if ctx.enabled:  # one run name for every rank (rank 0's clock)
        import torch.distributed as dist

        holder = [str(run_dir)]
        dist.broadcast_object_list(holder, src=0)
        run_dir = Path(holder[0])
    ckpt = None
    if known.resume:  # check before building anything: a mismatch names the differing fields
        ckpt = load_checkpoint(known.resume, device)
        check_config(ckpt["config"], to_dict(cfg), ignore=("runner", "preset"))
    if tuple(cfg.stages) != ("ppo",):
        if ctx.enabled:
            raise ConfigError(f"the stages {cfg.stages} run in one process; use --stages ppo")
        return _run_stages(cfg, run_dir, device, known.resume, ckpt)
    runner = make_runner(cfg, run_dir if ctx.is_main else None, ctx, device)
    if ckpt is not None:
        runner.load(ckpt, strict_config=False)
        log.info("resumed %s at iteration %d", known.resume, runner.iteration)
    log.info(
        "run directory: %s (%d env(s) x %d rank(s))", run_dir, cfg.runner.num_envs, ctx.world_size
    )
    try:
        runner.learn()
    except TrainingStopped as err:
        log.error("%s", err)
        return 1
    finally:
        runner.close()
        if ctx.enabled:
            import torch.distributed as dist

            dist.destroy_process_group()
    if ctx.is_main:
        log.info("done: %s (iteration %d)", runner.last_checkpoint, runner.iteration)
    return 0


def _run_stages(cfg: TrainConfig, run_dir: Path, device, resume: str | None, ckpt) -> int:
    """A multi-stage recipe (``guide.workflows.recipe``). ``--resume`` with a stage checkpoint
    of a run continues that run; with any other checkpoint (a shipped model) the first stage
    starts from its weights."""
    from guide.workflows.recipe import run_recipe, stage_checkpoint_names

    in_run = resume is not None and Path(resume).name in stage_checkpoint_names(cfg)
    result = run_recipe(
        cfg,
        run_dir,
        device,
        resume=in_run,
        init_weights=ckpt["model"] if ckpt is not None and not in_run else None,
    )
    log.info("run directory: %s; last checkpoint %s", run_dir, result.checkpoint)
    return 1 if result.stopped else 0


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    raise SystemExit(main())
