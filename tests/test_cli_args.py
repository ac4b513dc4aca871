"""Every ``guide <verb>`` parses with tyro over one frozen ``Args`` dataclass: ``--help`` exits
0, a malformed command line exits 2, a typical invocation parses into the intended configs
(nothing is run)."""

from __future__ import annotations

import dataclasses
import importlib
from pathlib import Path

import pytest

from guide.bench.config import get_bench_config
from guide.cli.main import VERBS, main
from guide.config.base import ConfigError
from guide.config.deploy import ExportConfig
from guide.config.eval import EvalConfig
from guide.config.terrain import TerrainConfig

HELP = {  # a flag of each verb's Args as tyro writes it (typed metavar, nested config fields)
    "eval": "--no-deployment-mode",
    "export": "--parity-steps INT",
    "play": "--layout-seed INT",
    "gait": "--seconds FLOAT",
    "terrain": "--terrain.maze-cells-hard INT",
    "bench": "--mujoco-sizes [INT [INT ...]]",
    "train": "--ppo.learning-rate",
    "demo": "--beta-time-fraction FLOAT",
}


def test_every_verb_has_a_help_entry():
    assert set(HELP) == set(VERBS)


@pytest.mark.parametrize("verb", list(HELP))
def test_help_exits_0_and_lists_the_args(verb, capsys):
    with pytest.raises(SystemExit) as exc:
        main([verb, "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert f"usage: guide {verb}" in out and HELP[verb] in out


@pytest.mark.parametrize(
    "argv",
    [
        ["eval", "--baseline", "oracle", "--episodes", "many"],
        ["eval", "--baseline", "oracle", "--setting", "moon"],
        ["export", "--out", "p.onnx"],  # --checkpoint is required
        ["play", "--kind", "moon"],
        ["gait", "--out", "g.png", "--vx"],
        ["terrain", "--kind", "maze"],  # --level is required
        ["bench", "--sizes", "64,256"],  # lists are separate words
        ["bench", "--bogus"],
    ],
)
def test_a_malformed_command_line_exits_2(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    assert "Traceback" not in capsys.readouterr().err


def _parse(verb: str, argv: list[str]):
    return importlib.import_module(f"guide.cli.{verb}").parse(argv)


def test_eval_parses_into_its_eval_config():
    args = _parse("eval", [
        "--checkpoint", "runs/r/last.pt", "--drive", "oracle", "--setting", "maze-hard",
        "--layouts", "10", "--episodes", "100", "--num-envs", "4", "--seed", "3",
        "--success-heading", "0.5", "--success-hold-s", "0.5", "--no-deterministic",
        "--no-deployment-mode", "--no-depth-noise", "--json", "o.json", "--backend", "mujoco",
    ])  # fmt: skip
    assert args.eval == EvalConfig(
        layouts=10, episodes=100, num_envs=4, seed=3, success_heading=0.5, success_hold_s=0.5,
        deterministic=False, deployment_mode=False, depth_noise=False,
    )  # fmt: skip
    assert (args.checkpoint, args.baseline, args.drive) == ("runs/r/last.pt", None, "oracle")
    assert (args.setting, args.json, args.backend, args.device) == (
        "maze-hard", "o.json", "mujoco", "cpu",
    )  # fmt: skip
    assert _parse("eval", ["--baseline", "explorer"]).eval == EvalConfig()


@pytest.mark.parametrize(
    "argv, message",
    [
        ([], "exactly one of --checkpoint CKPT or --baseline"),
        (["--checkpoint", "c.pt", "--baseline", "oracle"], "exactly one of"),
        (["--baseline", "oracle", "--drive", "oracle"], "--drive needs --checkpoint"),
        (["--baseline", "oracle", "--samples", "-1"], "--samples must be >= 0, got -1"),
        (["--baseline", "oracle", "--layouts", "5", "--episodes", "4"], "--episodes"),
    ],
)
def test_eval_refuses_bad_combinations(argv, message):
    with pytest.raises(ConfigError, match=message):
        _parse("eval", argv)


def test_export_parses_into_its_export_config():
    args = _parse("export", ["--checkpoint", "runs/r/last.pt", "--out", "exports/",
                             "--opset", "18", "--parity-tolerance", "1e-4"])  # fmt: skip
    assert args.checkpoint == Path("runs/r/last.pt") and args.out == "exports/"
    assert args.export == ExportConfig(opset=18, parity_tolerance=1e-4)


def test_play_parses_and_checks_its_options():
    args = _parse("play", ["--policy", "checkpoint", "--checkpoint", "c.pt", "--kind", "empty",
                           "--steps", "15", "--layout-seed", "2", "--min-dist", "2"])  # fmt: skip
    assert (args.policy, args.checkpoint, args.kind, args.steps) == ("checkpoint", "c.pt",
                                                                     "empty", 15)  # fmt: skip
    assert (args.layout_seed, args.min_dist, args.max_dist, args.png) == (2, 2.0, 9.0, "play.png")
    with pytest.raises(ConfigError, match="--policy checkpoint needs --checkpoint"):
        _parse("play", ["--policy", "checkpoint"])


def test_gait_parses_and_checks_the_command_range():
    args = _parse("gait", ["--out", "g.png", "--vx", "0.5", "--wz", "-0.3", "--noiseless"])
    assert args.command == (0.5, 0.0, -0.3) and args.noiseless and args.seconds == 4.0
    with pytest.raises(ConfigError, match=r"--vy 5.0 is outside the Lite3 range"):
        _parse("gait", ["--out", "g.png", "--vy", "5"])
    with pytest.raises(ConfigError, match="--seconds must be > 0"):
        _parse("gait", ["--out", "g.png", "--seconds", "0"])


def test_terrain_parses_into_its_terrain_config():
    args = _parse("terrain", ["--kind", "cluttered", "--level", "0.5", "--seed", "2",
                              "--depth-png", "d.png", "--terrain.clutter-count-hard", "12"])  # fmt: skip
    assert (args.kind, args.level, args.seed, args.png, args.depth_png) == (
        "cluttered", 0.5, 2, None, "d.png",
    )  # fmt: skip
    assert args.terrain == TerrainConfig(clutter_count_hard=12)


def test_bench_defaults_follow_quick_device_and_sizes():
    quick = get_bench_config("quick")
    args = _parse("bench", ["--quick", "--sizes", "4", "8", "--only", "env", "update_mfu",
                            "--repeats", "2", "--json", "b.json"])  # fmt: skip
    assert args.bench == dataclasses.replace(
        quick, sizes=(4, 8), train_sizes=None, only=("env", "update_mfu"), repeats=2
    )
    assert args.json == "b.json" and not args.list
    assert _parse("bench", []).bench == get_bench_config("full")
    assert _parse("bench", ["--device", "cuda"]).bench.sizes == (256, 1024, 2048)
    assert _parse("bench", ["--device", "cuda", "--quick"]).bench.sizes == quick.sizes
    explicit = _parse("bench", ["--device", "cuda", "--sizes", "64", "--train-sizes", "16"])
    assert explicit.bench.sizes == (64,) and explicit.bench.resolved_train_sizes == (16,)
    with pytest.raises(ConfigError, match="invalid device 'gpu'"):
        _parse("bench", ["--device", "gpu"])
