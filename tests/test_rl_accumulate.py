"""Training accumulates: a round ships when there is nothing to beat, the next resumes from the
shipped checkpoint and ships only when it scores higher; shipped checkpoints load and resume."""

from __future__ import annotations

import dataclasses
import json
import os
import signal

import pytest
import torch

from guide.rl.checkpoint import load_checkpoint, ship_checkpoint
from guide.rl.runner import Runner
from guide.workflows.accumulate import Protocol, RoundInterrupted, accumulate
from guide.workflows.factory import load_policy

PROTOCOL = Protocol(settings=("cluttered-easy",), episodes=2, layouts=1, timeout_s=5.0)
FAST = {"runner.iterations": 2, "runner.tensorboard": False, "env.episode_length_s": 2.0}


def test_rounds_resume_from_the_shipped_checkpoint_and_ship_only_improvements(tmp_path):
    models = tmp_path / "models"
    kw = dict(models_dir=models, protocol=PROTOCOL, out=tmp_path / "runs", progress=False)
    first = accumulate("smoke", minutes=5.0, overrides=FAST, **kw)
    assert first.shipped and first.previous is None
    shipped = models / "smoke-full.pt"
    record = json.loads((models / "smoke-full.json").read_text())
    assert record["score"] == first.score and record["protocol"]["episodes"] == 2
    assert record["protocol"]["timeout_s"] == 5.0
    assert len(record["lineage"]) == 1 and record["lineage"][0]["iteration"] == 2
    assert record["lineage"][0]["seed"] == 0 and record["lineage"][0]["overrides"] == FAST
    assert (models / "smoke-full-eval.md").is_file()
    ck = load_checkpoint(shipped)
    assert ck["meta"]["shipped"] and all(
        v.dtype == torch.float16 for v in ck["model"].values() if v.is_floating_point()
    )
    before = shipped.read_bytes()

    # the second round starts at the shipped iteration and trains two more
    second = accumulate("smoke", minutes=5.0, overrides={**FAST, "runner.iterations": 4}, **kw)
    assert second.previous == first.score
    assert load_checkpoint(second.run_dir / "last.pt")["iteration"] == 4
    if second.shipped:
        assert second.score > first.score
        assert json.loads((models / "smoke-full.json").read_text())["lineage"][-1]["iteration"] == 4
    else:  # not better: the shipped file and its record are untouched
        assert shipped.read_bytes() == before
        assert json.loads((models / "smoke-full.json").read_text()) == record
    assert not [p for p in models.iterdir() if p.name.startswith(".")]  # no candidate left over


def test_a_round_trains_on_the_configs_torch_threads(tmp_path, monkeypatch):
    """``runner.torch_threads`` holds for an accumulation round as for ``guide train``."""
    calls: list[int] = []
    monkeypatch.setattr(torch, "set_num_threads", calls.append)
    kw = dict(models_dir=tmp_path / "models", protocol=PROTOCOL, out=tmp_path / "runs",
              progress=False)  # fmt: skip
    accumulate("smoke", minutes=5.0, overrides={**FAST, "runner.torch_threads": 1}, **kw)
    assert calls == [1]
    calls.clear()
    accumulate("smoke", minutes=5.0, overrides={**FAST, "runner.iterations": 4}, **kw)
    assert calls == []  # 0: torch's default is left alone


def test_shipped_checkpoint_is_a_quarter_and_acts_like_the_original(tmp_path):
    from guide.cli.train import main as train_main

    out = tmp_path / "runs"
    assert train_main(["--preset", "smoke", "--out", str(out), "--runner.run-name", "r"]) == 0
    full = out / "r" / "last.pt"
    small = ship_checkpoint(full, tmp_path / "s.pt")
    assert small.stat().st_size < 0.4 * full.stat().st_size
    a, _ = load_policy(full)
    b, _ = load_policy(small)
    for (k, pa), pb in zip(a.state_dict().items(), b.state_dict().values()):
        assert pb.dtype == pa.dtype, k  # loaded back into the float32 model
        torch.testing.assert_close(pa, pb, atol=2e-3, rtol=1e-3)


def test_a_finished_run_can_be_scored_and_committed(tmp_path):
    import subprocess

    from guide.cli.train import main as train_main

    repo = tmp_path / "repo"
    repo.mkdir()
    for args in (["init", "-q"], ["config", "user.email", "t@t"], ["config", "user.name", "t"]):
        subprocess.run(["git", *args], cwd=repo, check=True)
    out = tmp_path / "runs"
    assert train_main(["--preset", "smoke", "--out", str(out), "--runner.run-name", "r"]) == 0
    res = accumulate(
        "smoke",
        models_dir=repo / "models",
        candidate=out / "r" / "last.pt",
        protocol=PROTOCOL,
        commit=True,
    )
    assert res.shipped and res.run_dir is None
    tracked = subprocess.run(
        ["git", "ls-files"], cwd=repo, check=True, capture_output=True, text=True
    ).stdout.split()
    assert "models/smoke-full.pt" in tracked and "models/smoke-full.json" in tracked
    msg = subprocess.run(
        ["git", "log", "-1", "--format=%s"], cwd=repo, check=True, capture_output=True, text=True
    ).stdout
    assert msg.startswith("models: smoke-full scores")

    # the shipped model moves to another protocol without training; rounds then compare under it
    record = json.loads((repo / "models" / "smoke-full.json").read_text())
    wider = dataclasses.replace(PROTOCOL, settings=("cluttered-easy", "maze-easy"))
    from guide.workflows.accumulate import rescore

    again = rescore("smoke", models_dir=repo / "models", protocol=wider, commit=True)
    now = json.loads((repo / "models" / "smoke-full.json").read_text())
    assert now["protocol"] == wider.as_dict() and set(now["metrics"]) == set(wider.settings)
    assert now["score"] == again.score and now["lineage"] == record["lineage"]
    assert now["rescored"] == [{**now["rescored"][0], "protocol": record["protocol"],
                                "score": record["score"]}]  # fmt: skip
    msg = subprocess.run(
        ["git", "log", "-1", "--format=%s"], cwd=repo, check=True, capture_output=True, text=True
    ).stdout
    assert msg.startswith("models: smoke-full rescored")
    import pytest

    with pytest.raises(FileNotFoundError, match="smoke-full.pt"):
        rescore("smoke", models_dir=tmp_path / "empty", protocol=wider)


def test_demo_reports_the_shipped_checkpoint_beside_its_own_run(tmp_path):
    from guide.cli.train import main as train_main
    from guide.workflows.demo import DemoConfig, run_demo

    out = tmp_path / "runs"
    assert train_main(["--preset", "smoke", "--out", str(out), "--runner.run-name", "r"]) == 0
    shipped = ship_checkpoint(out / "r" / "last.pt", tmp_path / "smoke-full.pt")
    cfg = DemoConfig(
        out=str(tmp_path / "report"),
        minutes=0.05,
        preset="smoke",
        settings=("cluttered-easy",),
        layouts=1,
        episodes=2,
        timeout_s=5.0,
        baselines=False,
        shipped=str(shipped),
    )
    report = run_demo(cfg).read_text()
    assert "shipped smoke-full.pt" in report and "GUIDE (full)" in report
    results = json.loads((tmp_path / "report" / "results.json").read_text())
    assert any("shipped" in row for row in results)


def test_the_demo_runs_the_chosen_stages_of_the_recipe_in_its_minutes(tmp_path):
    from guide.workflows.demo import DemoConfig, train_config

    assert train_config(DemoConfig(minutes=12.0), tmp_path).stages == ("estimator", "dagger", "ppo")
    cfg = train_config(DemoConfig(minutes=12.0, stages=("estimator", "dagger")), tmp_path)
    assert cfg.stages == ("estimator", "dagger")
    assert (cfg.estimator.max_time_s, cfg.dagger.max_time_s) == (120.0, 600.0)
    own = train_config(DemoConfig(preset="cpu-ppo", minutes=2.0, set=("seed=3",)), tmp_path)
    assert own.stages == ("ppo",) and own.runner.max_time_s == 120.0 and own.seed == 3


def test_the_demo_trains_with_its_short_budget_settings_unless_told_otherwise(tmp_path):
    from guide.config.base import override
    from guide.workflows.demo import SHORT_BUDGET, DemoConfig, train_config

    cfg = train_config(DemoConfig(set=("dagger.num_mini_batches=8",)), tmp_path)
    want = override(cfg, {**SHORT_BUDGET, "dagger.num_mini_batches": 8})
    assert cfg == want and cfg.dagger.num_mini_batches == 8  # --set wins
    assert cfg.dagger.updates_per_iteration == 32 and cfg.network.odometry_velocity == "command"
    preset = train_config(DemoConfig(short_budget=False), tmp_path)
    assert preset.dagger.updates_per_iteration == 8 and preset.dagger.teacher_behind == 2.5


def test_a_staged_round_continues_the_shipped_model_without_the_estimator(tmp_path):
    models = tmp_path / "models"
    kw = dict(models_dir=models, protocol=PROTOCOL, out=tmp_path / "runs", progress=False)
    staged = {
        **FAST,
        "stages": ("estimator", "dagger", "ppo"),
        "estimator.iterations": 1,
        "estimator.num_envs": 4,
        "estimator.num_steps": 4,
        "dagger.iterations": 1,
        "dagger.num_steps": 4,
        "dagger.updates_per_iteration": 1,
        "runner.iterations": 1,
    }
    first = accumulate("smoke", minutes=3.0, overrides=staged, **kw)
    assert first.shipped and sorted(p.name for p in first.run_dir.glob("*.pt")) == [
        "dagger.pt",
        "estimator.pt",
        "last.pt",
    ]
    lineage = json.loads((models / "smoke-full.json").read_text())["lineage"]
    # samples: estimator 4 envs x 4 steps, DAgger and PPO 4 envs x 4 resp. 8 steps
    assert lineage[0]["samples_total"] == 16 + 16 + 32
    assert lineage[0]["stages"] == ["estimator", "dagger", "ppo"]
    second = accumulate("smoke", minutes=3.0, overrides=staged, **kw)
    assert not (second.run_dir / "estimator.pt").exists()  # the shipped estimator continues
    dagger = load_checkpoint(second.run_dir / "dagger.pt")
    assert dagger["config"]["stages"] == ["dagger", "ppo"]
    # a continuing round's curricula span their whole range (the first round's did not)
    first_cur = load_checkpoint(first.run_dir / "dagger.pt")["config"]["env"]["curriculum"]
    cur = dagger["config"]["env"]["curriculum"]
    assert cur["goal_distance_init"] == [
        first_cur["goal_distance_init"][0],
        cur["goal_distance_max"],
    ]
    assert cur["max_init_level"] == cur["terrain_levels"] - 1
    assert first_cur["goal_distance_init"] != cur["goal_distance_init"]


def test_a_continuing_round_keeps_the_curriculum_it_is_given(tmp_path):
    models = tmp_path / "models"
    kw = dict(models_dir=models, protocol=PROTOCOL, out=tmp_path / "runs", progress=False)
    accumulate("smoke", minutes=5.0, overrides=FAST, **kw)
    record_path = models / "smoke-full.json"
    record = json.loads(record_path.read_text())
    record_path.write_text(json.dumps({**record, "score": -1.0}))  # any candidate ships
    given = {**FAST, "runner.iterations": 3, "env.curriculum.max_init_level": 0}
    second = accumulate("smoke", minutes=5.0, overrides=given, **kw)
    cur = load_checkpoint(second.run_dir / "last.pt")["config"]["env"]["curriculum"]
    assert cur["max_init_level"] == 0 and cur["goal_distance_init"][1] == cur["goal_distance_max"]
    assert second.shipped  # ... and its lineage row records the overrides as the round ran
    ran = json.loads(record_path.read_text())["lineage"][-1]["overrides"]
    assert ran["env.curriculum.max_init_level"] == 0
    assert ran["env.curriculum.goal_distance_init"] == cur["goal_distance_init"]


def test_a_round_counts_against_its_lineage_budget(tmp_path, monkeypatch):
    """``max_minutes``: a round that would take the shipped lineage past the budget is refused
    before it trains; a record's measured ``wall_minutes`` grow by each round that ships."""
    import guide.workflows.accumulate as acc

    models = tmp_path / "models"
    kw = dict(models_dir=models, protocol=PROTOCOL, out=tmp_path / "runs", progress=False)
    assert accumulate("smoke", minutes=5.0, overrides=FAST, max_minutes=5.0, **kw).shipped
    record_path = models / "smoke-full.json"
    record = json.loads(record_path.read_text())
    record_path.write_text(json.dumps({**record, "score": -1.0, "wall_minutes": 7.0}))
    more = {**FAST, "runner.iterations": 3}
    assert accumulate("smoke", minutes=5.0, overrides=more, max_minutes=12.0, **kw).shipped
    assert json.loads(record_path.read_text())["wall_minutes"] == 12.0
    monkeypatch.setattr(acc, "_train_round", lambda *a, **k: pytest.fail("it trained"))
    with pytest.raises(ValueError, match=r"12.0 min: a 5-min round .* \(3.0 min left\)"):
        accumulate("smoke", minutes=5.0, overrides=more, max_minutes=15.0, **kw)


def test_the_shipping_protocol_matches_the_shipped_record():
    """A field added to the protocol at its default leaves earlier records comparable, and
    the shipped record holds the protocol rounds are shipped under."""
    from pathlib import Path

    from guide.workflows.accumulate import SHIPPING_PROTOCOL

    record = Path(__file__).resolve().parents[1] / "models" / "cpu-full.json"
    assert SHIPPING_PROTOCOL.as_dict() == json.loads(record.read_text())["protocol"]
    assert dataclasses.replace(SHIPPING_PROTOCOL, physics_gap=None).as_dict() == Protocol().as_dict()
    assert Protocol(timeout_s=5.0).as_dict()["timeout_s"] == 5.0


def test_the_score_is_the_mean_sr_less_the_collision_rate_above_the_limit():
    metrics = {"a": {"sr": 90.0, "cr": 25.0}, "b": {"sr": 80.0, "cr": 10.0}}
    assert Protocol(cr_limit=15.0).score(metrics) == pytest.approx((80.0 + 80.0) / 2)
    assert Protocol(cr_limit=None).score(metrics) == pytest.approx(85.0)
    assert "cr_limit" not in Protocol(cr_limit=None).as_dict()  # as records before the field


def test_the_physics_check_costs_the_points_lost_through_mujoco_beyond_its_gap():
    metrics = {
        "cluttered-easy": {"sr": 95.0, "cr": 5.0}, "maze-easy": {"sr": 90.0, "cr": 5.0},
        "cluttered-easy@mujoco": {"sr": 80.0, "cr": 5.0},
        "maze-easy@mujoco": {"sr": 85.0, "cr": 5.0},
    }  # fmt: skip
    p = Protocol(settings=("cluttered-easy", "maze-easy"), physics_gap=10.0)
    assert p.physics_keys("maze-easy") == ("maze-easy@mujoco", "maze-easy")
    assert p.physics_losses(metrics) == {"cluttered-easy": 15.0, "maze-easy": 5.0}
    assert p.score(metrics) == pytest.approx((95.0 + 90.0 - 5.0) / 2)  # 5 points beyond the 10
    assert Protocol(settings=p.settings).score(metrics) == pytest.approx(92.5)  # no check
    other = dataclasses.replace(p, episodes=1000)  # the physics episodes differ from its own
    assert other.physics_keys("maze-easy") == ("maze-easy@mujoco", "maze-easy@surrogate")
    assert p.same_episodes(dataclasses.replace(p, physics_gap=5.0).as_dict())
    assert not p.same_episodes(Protocol(settings=p.settings).as_dict())
    assert "physics_settings" not in Protocol().as_dict()  # as records before the check


def test_the_physics_check_plays_its_settings_through_mujoco_on_the_same_episodes(monkeypatch):
    import guide.eval.report as report
    import guide.workflows.accumulate as acc
    import guide.workflows.evaluate as evaluate
    from guide.workflows.accumulate import _evaluate

    calls = []

    def fake_benchmark(factory, env_cfg, settings, cfg, device, plots=None, samples=8,
                       backend=None):  # fmt: skip
        calls.append((tuple(settings), cfg.episodes, backend))
        return {s: {"sr": 50.0 if backend == "mujoco" else 90.0, "cr": 0.0} for s in settings}

    monkeypatch.setattr(report, "run_benchmark", fake_benchmark)
    monkeypatch.setattr(evaluate, "controller_factory", lambda *a, **k: (None, None, "row"))
    p = Protocol(settings=("cluttered-easy", "maze-hard"), episodes=200, physics_gap=10.0)
    metrics = _evaluate("x.pt", p, "cpu")
    assert calls == [(("cluttered-easy", "maze-hard"), 200, None),
                     (("cluttered-easy", "maze-easy"), 200, "mujoco"),
                     (("maze-easy",), 200, "surrogate")]  # fmt: skip
    assert p.physics_losses(metrics) == {"cluttered-easy": 40.0, "maze-easy": 40.0}
    assert p.score(metrics) == pytest.approx((90.0 + 90.0 - 60.0) / 2)

    # a record of the same episodes without the check: only the check plays
    calls.clear()
    plain = dataclasses.replace(p, physics_gap=None)
    record = {"protocol": plain.as_dict(), "metrics": {s: metrics[s] for s in p.settings}}
    assert acc._shipped_metrics("x.pt", record, p, "cpu") == metrics
    assert [c[2] for c in calls] == [None, "mujoco", "surrogate"] and calls[0][0] == ()


def test_a_new_scoring_rule_rescores_the_record_without_evaluating(tmp_path, monkeypatch):
    """The same episodes under another ``cr_limit``: the record's metrics score the shipped
    model (a round compares with it, ``rescore`` moves the record), nothing is evaluated."""
    import guide.workflows.accumulate as acc

    def no_evaluation(*args, **kwargs):
        raise AssertionError("evaluated again")

    monkeypatch.setattr(acc, "_evaluate", no_evaluation)
    models = tmp_path / "models"
    models.mkdir()
    (models / "smoke-full.pt").write_bytes(b"weights")
    old = dataclasses.replace(PROTOCOL, cr_limit=None)
    metrics = {"cluttered-easy": {"sr": 90.0, "cr": 30.0}}
    record = {"protocol": old.as_dict(), "score": 90.0, "metrics": metrics, "lineage": []}
    (models / "smoke-full.json").write_text(json.dumps(record))
    assert acc._previous_score(models / "smoke-full.pt", record, PROTOCOL, "cpu") == 75.0
    res = acc.rescore("smoke", models_dir=models, protocol=PROTOCOL)
    now = json.loads((models / "smoke-full.json").read_text())
    assert (res.score, res.previous) == (75.0, 90.0)
    assert now["protocol"] == PROTOCOL.as_dict() and now["score"] == 75.0
    assert now["metrics"] == metrics and now["rescored"][0]["protocol"] == old.as_dict()
    other_episodes = dataclasses.replace(PROTOCOL, episodes=3)
    with pytest.raises(AssertionError, match="evaluated again"):
        acc._previous_score(models / "smoke-full.pt", record, other_episodes, "cpu")


def test_a_second_lineage_replaces_the_shipped_model_only_when_it_scores_higher(tmp_path):
    import pytest

    from guide.workflows.accumulate import promote

    def lineage(folder, score, minutes, protocol=PROTOCOL):
        folder.mkdir()
        (folder / "smoke-full.pt").write_bytes(f"weights {score}".encode())
        (folder / "smoke-full-eval.md").write_text(f"{score}")
        (folder / "smoke-full-cluttered-easy_trajectories.png").write_bytes(f"{score}".encode())
        (folder / "smoke-fuller.pt").write_bytes(b"another model's")
        lin = [{"minutes": minutes / 2, "samples_total": n} for n in (5, 9)]
        rec = {"protocol": protocol.as_dict(), "score": score, "metrics": {}, "lineage": lin}
        (folder / "smoke-full.json").write_text(json.dumps(rec))

    models, second, third, other = (tmp_path / n for n in ("models", "two", "three", "other"))
    lineage(models, 50.0, 200.0)
    lineage(second, 60.0, 30.0)
    lineage(third, 55.0, 20.0)
    lineage(other, 99.0, 20.0, dataclasses.replace(PROTOCOL, episodes=3))
    res = promote(second, "smoke", models_dir=models)
    assert res.shipped and (res.score, res.previous) == (60.0, 50.0)
    assert (models / "smoke-full.pt").read_bytes() == b"weights 60.0"
    assert (models / "smoke-full-cluttered-easy_trajectories.png").read_bytes() == b"60.0"
    record = json.loads((models / "smoke-full.json").read_text())
    assert record["score"] == 60.0 and len(record["lineage"]) == 2
    assert record["replaced"] == {"score": 50.0, "minutes": 200.0, "samples_total": 9}
    assert (models / "smoke-fuller.pt").read_bytes() == b"another model's"  # not this name's

    before = {p.name: p.read_bytes() for p in models.iterdir()}
    assert not promote(third, "smoke", models_dir=models).shipped  # 55 does not beat 60
    with pytest.raises(ValueError, match="protocol"):
        promote(other, "smoke", models_dir=models)
    with pytest.raises(FileNotFoundError, match="smoke-full.pt"):
        promote(tmp_path / "none", "smoke", models_dir=models)
    assert {p.name: p.read_bytes() for p in models.iterdir()} == before


def test_a_lineage_can_be_promoted_on_episodes_neither_was_selected_on(tmp_path, monkeypatch):
    """``promote(..., protocol=...)``: both models are evaluated on the same other episodes
    and those scores decide; the shipped record keeps its lineage's protocol and score."""
    import guide.workflows.accumulate as acc

    held_out = dataclasses.replace(PROTOCOL, episodes=4, seed=2)
    srs = {"models": 70.0, "two": 80.0, "three": 60.0}  # by whose weights a file holds
    evaluated = []

    def evaluate(path, protocol, device, plots=None):
        assert protocol == held_out
        evaluated.append(path.read_bytes().decode().split()[-1])
        return {"cluttered-easy": {"sr": srs[evaluated[-1]], "cr": 20.0}}

    monkeypatch.setattr(acc, "_evaluate", evaluate)
    for folder, score in (("models", 90.0), ("two", 85.0), ("three", 99.0)):
        (tmp_path / folder).mkdir()
        (tmp_path / folder / "smoke-full.pt").write_bytes(f"weights {folder}".encode())
        rec = {"protocol": PROTOCOL.as_dict(), "score": score, "metrics": {},
               "lineage": [{"minutes": 1.0, "samples_total": 5}]}  # fmt: skip
        (tmp_path / folder / "smoke-full.json").write_text(json.dumps(rec))
    models = tmp_path / "models"
    res = acc.promote(tmp_path / "two", "smoke", models_dir=models, protocol=held_out)
    assert res.shipped and (res.score, res.previous) == (75.0, 65.0)  # SR less CR above 15
    assert sorted(evaluated) == ["models", "two"]
    record = json.loads((models / "smoke-full.json").read_text())
    assert (models / "smoke-full.pt").read_bytes() == b"weights two"
    assert record["score"] == 85.0 and record["protocol"] == PROTOCOL.as_dict()
    assert record["promoted"]["protocol"] == held_out.as_dict()
    assert (record["promoted"]["score"], record["promoted"]["replaced_score"]) == (75.0, 65.0)
    res = acc.promote(tmp_path / "three", "smoke", models_dir=models, protocol=held_out)
    assert not res.shipped and (res.score, res.previous) == (55.0, 75.0)  # its 99 does not count
    assert evaluated[2:] == ["three", "two"]
    assert (models / "smoke-full.pt").read_bytes() == b"weights two"


def test_a_round_can_be_decided_on_episodes_no_round_was_selected_on(tmp_path, monkeypatch):
    """``accumulate(..., confirm=...)``: a candidate below the record on the protocol's episodes
    ships when it scores higher than the shipped model on the confirm protocol's; the record
    keeps the protocol's score, and the next round reuses the shipped model's confirm figures."""
    import guide.workflows.accumulate as acc
    from guide.cli.train import main as train_main

    out = tmp_path / "runs"
    assert train_main(["--preset", "smoke", "--out", str(out), "--runner.run-name", "r"]) == 0
    models = tmp_path / "models"
    models.mkdir()
    (models / "smoke-full.pt").write_bytes(b"weights shipped")
    rec = {"protocol": PROTOCOL.as_dict(), "score": 90.0, "metrics": {},
           "lineage": [{"minutes": 1.0, "samples_total": 5, "iteration": 0}]}  # fmt: skip
    (models / "smoke-full.json").write_text(json.dumps(rec))
    confirm = dataclasses.replace(PROTOCOL, episodes=4, seed=4)
    srs = {(False, 0): 80.0, (False, 4): 75.0, (True, 4): 70.0}  # (shipped?, seed): SR
    evaluated = []

    def evaluate(path, protocol, device, plots=None):
        shipped = path.parent == models
        evaluated.append((shipped, protocol.seed))
        return {"cluttered-easy": {"sr": srs[shipped, protocol.seed], "cr": 0.0}}

    monkeypatch.setattr(acc, "_evaluate", evaluate)
    res = accumulate("smoke", models_dir=models, candidate=out / "r" / "last.pt",
                     protocol=PROTOCOL, confirm=confirm)  # fmt: skip
    assert res.shipped and (res.score, res.previous) == (80.0, 90.0)
    assert (res.confirmed["score"], res.confirmed["replaced_score"]) == (75.0, 70.0)
    assert sorted(evaluated) == [(False, 0), (False, 4), (True, 4)]
    record = json.loads((models / "smoke-full.json").read_text())
    assert record["score"] == 80.0 and record["protocol"] == PROTOCOL.as_dict()
    assert record["confirmed"]["protocol"] == confirm.as_dict()
    assert record["lineage"][-1]["confirmed_score"] == 75.0
    shipped = (models / "smoke-full.pt").read_bytes()

    srs[False, 4] = 74.0  # the next candidate: below the shipped model's 75 on those episodes
    evaluated.clear()
    res = accumulate("smoke", models_dir=models, candidate=out / "r" / "last.pt",
                     protocol=PROTOCOL, confirm=confirm)  # fmt: skip
    assert not res.shipped and res.confirmed["replaced_score"] == 75.0
    assert evaluated == [(False, 0), (False, 4)]  # the shipped model's figures from its record
    assert (models / "smoke-full.pt").read_bytes() == shipped
    with pytest.raises(ValueError, match="another seed"):
        accumulate("smoke", models_dir=models, candidate=out / "r" / "last.pt",
                   protocol=PROTOCOL, confirm=PROTOCOL)  # fmt: skip


def test_a_lineage_over_the_training_budget_does_not_count(tmp_path):
    """``promote(..., max_minutes=...)``: a source that trained longer is refused; a shipped
    lineage that did is replaced by one within the budget, though it scored higher."""
    from guide.workflows.accumulate import promote

    def lineage(folder, score, minutes):
        folder.mkdir()
        (folder / "smoke-full.pt").write_bytes(f"weights {score}".encode())
        lin = [{"minutes": minutes / 2, "samples_total": n} for n in (5, 9)]
        rec = {"protocol": PROTOCOL.as_dict(), "score": score, "metrics": {}, "lineage": lin}
        (folder / "smoke-full.json").write_text(json.dumps(rec))

    models, within, over = (tmp_path / n for n in ("models", "within", "over"))
    lineage(models, 90.0, 229.0)
    lineage(within, 89.0, 239.0)
    assert not promote(within, "smoke", models_dir=models, max_minutes=240.0).shipped
    shipped = json.loads((models / "smoke-full.json").read_text())
    shipped["wall_minutes"] = 242.0  # measured: its budgets left the checkpoint writes out
    (models / "smoke-full.json").write_text(json.dumps(shipped))
    lineage(over, 95.0, 241.0)
    with pytest.raises(ValueError, match="241.0 min, over the 240-min budget"):
        promote(over, "smoke", models_dir=models, max_minutes=240.0)
    assert not promote(within, "smoke", models_dir=models).shipped  # 89 < 90: no budget given
    res = promote(within, "smoke", models_dir=models, max_minutes=240.0)
    assert res.shipped and (res.score, res.previous) == (89.0, 90.0)
    assert (models / "smoke-full.pt").read_bytes() == b"weights 89.0"
    replaced = json.loads((models / "smoke-full.json").read_text())["replaced"]
    assert replaced == {"score": 90.0, "minutes": 242.0, "samples_total": 9,
                        "over_budget_minutes": 240.0}  # fmt: skip
    lineage(tmp_path / "lower", 80.0, 100.0)  # both within: the scores decide again
    assert not promote(tmp_path / "lower", "smoke", models_dir=models, max_minutes=240.0).shipped


def test_an_interrupted_round_scores_and_ships_nothing(tmp_path, monkeypatch):
    install = Runner._install_signals

    def signalled(self):  # SIGTERM arrives as the training loop starts
        old = install(self)
        os.kill(os.getpid(), signal.SIGTERM)
        return old

    original = signal.signal(signal.SIGTERM, signal.default_int_handler)
    monkeypatch.setattr(Runner, "_install_signals", signalled)
    models = tmp_path / "models"
    try:
        with pytest.raises(RoundInterrupted, match="nothing scored or shipped") as err:
            accumulate("smoke", models_dir=models, minutes=5.0, protocol=PROTOCOL,
                       out=tmp_path / "runs", progress=False, overrides=FAST)  # fmt: skip
    finally:
        signal.signal(signal.SIGTERM, original)
    assert load_checkpoint(err.value.run_dir / "last.pt")["iteration"] == 1  # saved, resumable
    assert not models.exists() or not any(models.iterdir())
