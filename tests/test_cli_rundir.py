"""Run directories: a training run never writes into another run's folder (guide.workflows.rundir,
``guide train``'s ``--resume`` / ``--force``)."""

from __future__ import annotations

import dataclasses
import json
import signal

import pytest

from guide.cli.main import main
from guide.config.rl import get_train_config
from guide.rl.checkpoint import load_checkpoint, ship_checkpoint
from guide.workflows.rundir import RunDirError, plan_run_dir

SMOKE = get_train_config("smoke")
STAGED = dataclasses.replace(SMOKE, stages=("estimator", "dagger", "ppo"))


def _touch(folder, *names):
    folder.mkdir(parents=True, exist_ok=True)
    for n in names:
        (folder / n).write_bytes(b"x")


def _named(cfg, out, name):
    return dataclasses.replace(
        cfg, runner=dataclasses.replace(cfg.runner, out=str(out), run_name=name)
    )


# -- the decision, on folders of empty files (nothing is trained) ----------------------------------


def test_a_named_run_dir_holding_a_run_is_refused_unless_forced(tmp_path):
    run = tmp_path / "r"
    _touch(run, "last.pt", "config.json", "events.out.tfevents.1", "notes.txt")
    with pytest.raises(RunDirError, match=r"already holds a run .*--resume .*last.pt.*--force"):
        plan_run_dir(_named(SMOKE, tmp_path, "r"))
    plan = plan_run_dir(_named(SMOKE, tmp_path, "r"), force=True)
    assert plan.path == run and not plan.continues
    assert sorted(p.name for p in run.iterdir()) == ["notes.txt"]  # the run's files only
    assert plan_run_dir(_named(SMOKE, tmp_path, "fresh")).path == tmp_path / "fresh"


def test_resume_of_the_latest_checkpoint_continues_in_the_run(tmp_path):
    run = tmp_path / "r"
    _touch(run, "last.pt", "model_000005.pt", "config.json")
    plan = plan_run_dir(SMOKE, run / "last.pt")
    assert plan.continues and plan.path == run.resolve()


@pytest.mark.parametrize("older", ["model_000005.pt", "estimator.pt"])
def test_resume_of_an_older_checkpoint_writes_a_new_run_beside_it(tmp_path, older):
    run = tmp_path / "r"
    _touch(run, "last.pt", "estimator.pt", "model_000005.pt", "config.json")
    for cfg in (SMOKE, STAGED):
        plan = plan_run_dir(cfg, run / older)
        assert not plan.continues and plan.path.parent == run.parent.resolve()
        assert plan.path != run.resolve() and "not the latest checkpoint" in plan.note
    # naming the old run's folder for it is refused
    with pytest.raises(RunDirError):
        plan_run_dir(_named(SMOKE, tmp_path, "r"), run / older, explicit=True)


def test_staged_run_continues_from_its_latest_stage_checkpoint(tmp_path):
    run = tmp_path / "r"
    _touch(run, "estimator.pt", "dagger.pt", "events.out.tfevents.1")
    assert plan_run_dir(STAGED, run / "dagger.pt").continues
    assert not plan_run_dir(STAGED, run / "estimator.pt").continues


def test_resume_of_a_checkpoint_outside_a_run_writes_under_runner_out(tmp_path):
    models = tmp_path / "models"
    _touch(models, "cpu-full.pt", "cpu-full.json")
    cfg = _named(SMOKE, tmp_path / "runs", "")
    plan = plan_run_dir(cfg, models / "cpu-full.pt")
    assert not plan.continues and plan.path.parent == tmp_path / "runs"
    assert "not in a run directory" in plan.note
    # two fresh names in one second stay distinct
    plan.path.mkdir(parents=True)
    assert plan_run_dir(cfg, models / "cpu-full.pt").path != plan.path


# -- guide train end to end (smoke preset, one or two iterations) --------------------------------


def _train(out, *extra):
    args = ["train", "--preset", "smoke", "--out", str(out), "--runner.run-name", "r"]
    return main([*args, *extra])


def test_second_train_is_refused_and_leaves_the_first_run_alone(tmp_path, capsys):
    out = tmp_path / "runs"
    assert _train(out, "--iterations", "1") == 0
    run = out / "r"
    before = {p.name: p.read_bytes() for p in run.iterdir()}
    capsys.readouterr()
    assert _train(out, "--iterations", "1", "--seed", "3") == 2
    err = capsys.readouterr().err
    assert "already holds a run" in err and "Traceback" not in err and err.count("\n") == 1
    assert {p.name: p.read_bytes() for p in run.iterdir()} == before
    assert _train(out, "--iterations", "1", "--seed", "3", "--force") == 0
    cfg = json.loads((run / "config.json").read_text())["config"]
    assert cfg["seed"] == 3 and load_checkpoint(run / "last.pt")["iteration"] == 1
    assert len(list(run.glob("events.out.tfevents.*"))) == 1  # the first run's events went


def test_resume_older_checkpoint_keeps_the_run_and_latest_appends(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "runs"
    assert _train(out, "--iterations", "2", "--runner.keep-interval", "1") == 0
    run = out / "r"
    last = (run / "last.pt").read_bytes()
    assert main(["train", "--resume", str(run / "model_000001.pt"), "--iterations", "2"]) == 0
    assert (run / "last.pt").read_bytes() == last  # the iteration-2 checkpoint is untouched
    new = [d for d in out.iterdir() if d.name != "r"]
    assert len(new) == 1 and load_checkpoint(new[0] / "last.pt")["iteration"] == 2
    info = json.loads((new[0] / "config.json").read_text())["config"]["runner"]
    assert info["run_name"] == new[0].name  # the config says where the run went
    # the run's latest checkpoint continues the run in its own folder
    assert main(["train", "--resume", str(run / "last.pt"), "--iterations", "3"]) == 0
    assert load_checkpoint(run / "last.pt")["iteration"] == 3
    # a shipped model (outside any run directory) is never written beside
    models = tmp_path / "models"
    models.mkdir()
    ship_checkpoint(run / "last.pt", models / "m.pt")
    assert main(["train", "--resume", str(models / "m.pt"), "--iterations", "4"]) == 0
    assert [p.name for p in models.iterdir()] == ["m.pt"]
    assert len(list((tmp_path / "runs").iterdir())) == 3  # r, the branch, the shipped one's


def test_interrupted_run_saves_its_checkpoint_and_exits_130(tmp_path, monkeypatch, capsys):
    from guide.rl.runner import Runner

    iterate = Runner.iterate

    def interrupted(self):  # Ctrl-C arrives during the first iteration
        if self.iteration == 0:
            signal.raise_signal(signal.SIGINT)
        return iterate(self)

    monkeypatch.setattr(Runner, "iterate", interrupted)
    out = tmp_path / "runs"
    assert _train(out, "--iterations", "5") == 130
    assert load_checkpoint(out / "r" / "last.pt")["iteration"] == 1
    assert "done" not in capsys.readouterr().err


@pytest.mark.parametrize("iterations", ["0", "-1"])
def test_train_rejects_iterations_below_one_before_writing(tmp_path, capsys, iterations):
    assert _train(tmp_path / "runs", "--iterations", iterations) == 2
    assert "--iterations" in capsys.readouterr().err and not (tmp_path / "runs").exists()


def test_interrupted_recipe_exits_130_with_its_stage_checkpoint(tmp_path, monkeypatch):
    from guide.rl.estimator import EstimatorTrainer

    iterate = EstimatorTrainer.iterate

    def interrupted(self):
        signal.raise_signal(signal.SIGINT)
        return iterate(self)

    monkeypatch.setattr(EstimatorTrainer, "iterate", interrupted)
    small = ["--estimator.iterations", "3", "--estimator.num-envs", "2", "--estimator.num-steps",
             "4", "--estimator.num-mini-batches", "1", "--estimator.num-epochs", "1"]  # fmt: skip
    out = tmp_path / "runs"
    assert _train(out, "--stages", "estimator", "ppo", *small) == 130
    ckpt = load_checkpoint(out / "r" / "estimator.pt")
    assert ckpt["iteration"] == 1 and not ckpt["complete"]
    assert not (out / "r" / "last.pt").exists()
