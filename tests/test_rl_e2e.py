"""End to end: ``guide train`` on the real env and network (smoke preset), resume, load_policy."""

from __future__ import annotations

import json

import pytest
import torch

from guide.cli.train import main as train_main
from guide.config.base import ConfigError
from guide.config.rl import TrainConfig
from guide.rl.checkpoint import CheckpointError, load_checkpoint, slim_checkpoint
from guide.workflows.factory import load_policy


def test_train_resume_and_load_policy(tmp_path):
    out = tmp_path / "runs"
    args = ["--preset", "smoke", "--out", str(out), "--runner.run-name", "r", "--seed", "4"]
    assert train_main(args + ["--iterations", "1", "--ppo.learning-rate", "5e-4"]) == 0
    run = out / "r"
    info = json.loads((run / "config.json").read_text())
    assert info["config"]["ppo"]["learning_rate"] == 5e-4 and info["git_hash"]
    assert list(run.glob("events.out.tfevents.*"))  # TensorBoard scalars
    ckpt = load_checkpoint(run / "last.pt")
    assert ckpt["iteration"] == 1
    # resume continues the same run (its config from the checkpoint) up to iteration 2
    assert train_main(["--resume", str(run / "last.pt"), "--iterations", "2"]) == 0
    assert load_checkpoint(run / "last.pt")["iteration"] == 2
    slim = slim_checkpoint(run / "last.pt", tmp_path / "policy.pt")
    assert slim.stat().st_size < (run / "last.pt").stat().st_size
    model, cfg = load_policy(slim, "cpu")
    assert isinstance(cfg, TrainConfig) and cfg.seed == 4 and cfg.preset == "smoke"
    assert not model.training
    obs_shapes = {k: tuple(v) for k, v in ckpt["meta"]["obs_shapes"].items()}
    obs = {k: torch.zeros(2, *s) for k, s in obs_shapes.items()}
    out_act = model.act(obs, model.initial_state(2, "cpu"), deterministic=True)
    assert out_act.action.shape == (2, 3) and torch.isfinite(out_act.action).all()
    # a resumed run with another architecture-defining field fails, naming it
    with pytest.raises(CheckpointError, match=r"variant: checkpoint 'full' != run 'no-target'"):
        train_main(
            [
                "--resume",
                str(run / "last.pt"),
                "--preset",
                "smoke",
                "--seed",
                "4",
                "--variant",
                "no-target",
                "--ppo.learning-rate",
                "5e-4",
            ]
        )


def test_unknown_preset_and_variant_list_valid_ones():
    with pytest.raises(ConfigError, match="valid presets: cpu, cpu-ppo, paper, smoke"):
        train_main(["--preset", "fast"])
    with pytest.raises(ConfigError, match="valid variants: full, .*single-critic"):
        train_main(["--preset", "smoke", "--variant", "nope"])


def test_single_critic_variant_end_to_end():
    from guide.config.base import override
    from guide.config.rl import get_train_config
    from guide.workflows.factory import make_runner

    cfg = override(get_train_config("smoke"), {"variant": "single-critic", "runner.num_envs": 2})
    run = make_runner(cfg)
    assert run.value_groups == ("total",)
    stats = run.iterate()
    assert run.storage.rewards.shape == (cfg.ppo.num_steps, 2, 1)
    assert "loss/value_total" in stats and torch.isfinite(torch.tensor(stats["loss/value"]))


def test_rollout_after_an_update_replays_exactly():
    """The PPO update must see the policy that acted: ``evaluate`` on the stored rollout gives
    the collection-time action distribution to float precision, also after the weights moved
    (the 7 cached depth features of ``act`` are re-encoded before each rollout)."""
    from guide.config.base import override
    from guide.config.rl import get_train_config
    from guide.rl.ppo import gaussian_kl
    from guide.workflows.factory import make_runner

    cfg = override(
        get_train_config("smoke"),
        {"runner.num_envs": 3, "ppo.num_steps": 12, "ppo.learning_rate": 1e-2},
    )
    run = make_runner(cfg)
    for it in range(3):
        run.collect()
        mb = next(run.storage.mini_batches(1, 1, run.generator))
        with torch.no_grad():
            out = run.model.evaluate(mb.obs, mb.state0, mb.done_prev, mb.actions)
            std = out.log_std.exp().expand_as(out.mean)
            kl = gaussian_kl(mb.old_mean, mb.old_std, out.mean, std)
        assert float(kl.max()) < 1e-8, f"iteration {it}: replay KL {float(kl.max()):.3g}"
        torch.testing.assert_close(out.mean, mb.old_mean, atol=1e-5, rtol=1e-5)
        run.ppo.update(run.storage, run.generator)
        run.state = run.model.detach_state(run.state)
