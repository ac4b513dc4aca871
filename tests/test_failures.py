"""Bad input and failing environments: one line on stderr and the documented exit code
(``guide.cli.errors``), never a traceback or a silent wrong result."""

from __future__ import annotations

import errno
from pathlib import Path

import pytest
import torch

from guide.cli.errors import classify, run_guarded
from guide.cli.main import main
from guide.config.base import ConfigError, DeviceError, check_device_name, require_device
from guide.config.eval import EvalConfig
from guide.config.rl import RunnerConfig
from guide.rl.checkpoint import FORMAT_VERSION, CheckpointError, atomic_save, load_checkpoint

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "models" / "cpu-full.pt"
ORACLE = ["eval", "--baseline", "oracle", "--setting", "maze-easy", "--layouts", "1",
          "--episodes", "1", "--num-envs", "1", "--no-deployment-mode"]  # fmt: skip
NO_CUDA = "CUDA requested (--device cuda) but torch.cuda.is_available() is False"


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.count("\n") == 1, err
    return err


def _bad_weights(path: Path) -> Path:
    model = {"actor.0.weight": torch.ones(2, 2), "critic.3.bias": torch.tensor([1.0, float("nan")])}
    model["log_std"] = torch.tensor([0.0, float("inf")], dtype=torch.float16)
    ckpt = {"format_version": FORMAT_VERSION, "iteration": 3, "model": model, "optimizer": {},
            "config": {}, "rng": {}}  # fmt: skip
    return atomic_save(ckpt, path)


# -- devices --------------------------------------------------------------------------------------


def test_device_names_and_absent_cuda(monkeypatch):
    for name in ("cpu", "cuda", "cuda:1", "mps"):
        assert check_device_name(name) == name
    with pytest.raises(DeviceError, match=r"invalid device 'banana' \(valid: cpu, cuda, cuda:N"):
        check_device_name("banana")
    with pytest.raises(ConfigError, match="invalid device 'gpu'"):
        RunnerConfig(device="gpu")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(DeviceError, match=r"CUDA requested \(--device cuda\) but"):
        require_device("cuda")


@pytest.mark.parametrize(
    "argv",
    [
        ["train", "--preset", "smoke", "--out", "{tmp}"],
        ["eval", "--checkpoint", str(SHIPPED)],
        ["play", "--steps", "1", "--png", "{tmp}/p.png"],
        ["bench", "--only", "env_step"],
    ],
    ids=["train", "eval", "play", "bench"],
)
def test_every_verb_names_a_bad_or_absent_device(argv, tmp_path, monkeypatch, capsys):
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    assert main([*argv, "--device", "banana"]) == 2
    assert "invalid device 'banana' (valid: cpu, cuda, cuda:N, mps)" in _one_line_error(capsys)
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert main([*argv, "--device", "cuda"]) == 2
    err = _one_line_error(capsys)
    assert NO_CUDA in err and "corrupt" not in err
    assert not list(tmp_path.iterdir())  # nothing was written


def test_load_checkpoint_on_absent_cuda_is_not_called_corrupt(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(DeviceError, match="CUDA requested"):
        load_checkpoint(SHIPPED, "cuda")


# -- checkpoints ------------------------------------------------------------------------------------


def test_non_finite_weights_are_named_at_load(tmp_path, capsys):
    bad = _bad_weights(tmp_path / "bad.pt")
    with pytest.raises(
        CheckpointError, match=r"NaN / inf in model tensor\(s\) critic.3.bias, log_std"
    ):
        load_checkpoint(bad)
    assert main(["eval", "--checkpoint", str(bad), "--setting", "maze-easy"]) == 2
    assert "critic.3.bias" in capsys.readouterr().err


def test_checkpoint_errors_of_train_and_export_are_one_line(tmp_path, capsys):
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    assert main(["train", "--resume", str(tmp_path / "missing.pt")]) == 2
    assert "does not exist" in _one_line_error(capsys)
    assert main(["export", "--checkpoint", str(junk), "--out", str(tmp_path / "p.onnx")]) == 2
    assert "corrupt or not a guide checkpoint" in _one_line_error(capsys)
    # resuming with another variant names the field, on one line
    assert main(["train", "--resume", str(SHIPPED), "--variant", "no-target"]) == 2
    assert "variant: checkpoint 'full' != run 'no-target'" in _one_line_error(capsys)
    # --debug (before the verb or among its arguments) shows the error with its traceback
    with pytest.raises(CheckpointError, match="does not exist"):
        main(["--debug", "train", "--resume", str(tmp_path / "missing.pt")])
    with pytest.raises(CheckpointError, match="corrupt"):
        main(["export", "--checkpoint", str(junk), "--out", str(tmp_path / "p.onnx"), "--debug"])


# -- exit codes of environment failures ---------------------------------------------------------------


def test_classify_exit_codes():
    full = OSError(errno.ENOSPC, "No space left on device", "runs/r/last.pt")
    assert classify(full) == (1, "the disk is full (No space left on device: runs/r/last.pt)")
    torch_full = RuntimeError("[enforce fail at inline_container.cc:626] . unexpected pos 64 vs 0")
    assert classify(torch_full)[0] == 1 and "disk is probably full" in classify(torch_full)[1]
    assert classify(PermissionError(errno.EACCES, "Permission denied", "/ro/x.json")) == (
        2,
        "Permission denied: /ro/x.json",
    )
    assert classify(ConfigError("fields differ:\n  a: 1 != 2\n  b: 3 != 4")) == (
        2,
        "fields differ: a: 1 != 2; b: 3 != 4",
    )
    assert classify(RuntimeError("a bug")) is None  # not ours: its traceback shows

    def interrupted(argv):
        raise KeyboardInterrupt

    assert run_guarded("train", interrupted, []) == 130


@pytest.mark.parametrize(
    "error",
    [
        OSError(errno.ENOSPC, "No space left on device"),
        RuntimeError("[enforce fail at inline_container.cc:626] . unexpected pos 128 vs 64"),
    ],
    ids=["enospc", "torch"],
)
def test_train_on_a_full_disk_exits_1(tmp_path, monkeypatch, capsys, error):
    import guide.rl.runner

    def full(obj, path):
        raise error

    monkeypatch.setattr(guide.rl.runner, "atomic_save", full)
    args = ["train", "--preset", "smoke", "--iterations", "1", "--out", str(tmp_path)]
    assert main([*args, "--runner.no-tensorboard"]) == 1
    assert "disk" in _one_line_error(capsys)


def test_help_still_works():
    for argv in (["train", "--help"], ["--debug", "eval", "--help"]):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 0


# -- eval -------------------------------------------------------------------------------------------------


def test_eval_sizes_are_validated():
    with pytest.raises(ConfigError, match="--layouts"):
        EvalConfig(layouts=0)
    with pytest.raises(ConfigError, match="--episodes"):
        EvalConfig(layouts=2, episodes=0)


@pytest.mark.parametrize(
    "extra", [["--episodes", "0"], ["--layouts", "0"], ["--num-envs", "0"], ["--samples", "-1"]]
)
def test_eval_rejects_bad_sizes(extra, capsys):
    assert main([*ORACLE, *extra]) == 2
    assert extra[0] in _one_line_error(capsys)


@pytest.mark.parametrize("option", ["--json", "--markdown", "--plots"])
def test_eval_checks_its_outputs_before_the_first_episode(option, tmp_path, monkeypatch, capsys):
    import guide.eval.report

    def never(*args, **kwargs):
        raise AssertionError("an episode ran before the outputs were checked")

    monkeypatch.setattr(guide.eval.report, "run_benchmark", never)
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    assert main([*ORACLE, option, str(blocker / "x")]) == 2
    assert f"{option} {blocker / 'x'}: cannot write there" in _one_line_error(capsys)
    if option != "--plots":
        assert main([*ORACLE, option, str(tmp_path)]) == 2  # a folder given for a file
        assert "is a directory" in _one_line_error(capsys)


def test_eval_prints_the_tables_before_a_failing_write(tmp_path, monkeypatch, capsys):
    import guide.cli.eval

    monkeypatch.setattr(guide.cli.eval, "check_outputs", lambda args: None)
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    assert main([*ORACLE, "--json", str(blocker / "x.json")]) == 1
    captured = capsys.readouterr()
    assert "| Oracle (shortest path) | 100.0 |" in captured.out
    assert "writing the results failed" in captured.err


def test_train_into_an_unwritable_out_fails_before_the_build(tmp_path, monkeypatch, capsys):
    import guide.workflows.factory

    def never(*args, **kwargs):
        raise AssertionError("the env was built before the run directory was checked")

    monkeypatch.setattr(guide.workflows.factory, "make_runner", never)
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    assert main(["train", "--preset", "smoke", "--out", str(blocker / "runs")]) == 2
    assert str(blocker) in _one_line_error(capsys)
