"""Tests of the benchmark harness (guide.bench, guide bench): structure, JSON, errors, timing."""

from __future__ import annotations

import math

import numpy as np
import pytest

import guide.bench.harness as harness
from guide.bench import (
    FIGURES,
    BenchConfig,
    evaluate_targets,
    format_table,
    load_results,
    run_benchmarks,
    save_results,
    time_call,
    validate_results,
)
from guide.bench.harness import DEPTH_BACKENDS, TERRAIN_KINDS, PeakMemory
from guide.config.base import ConfigError
from guide.config.rl import get_train_config

TINY = BenchConfig(
    sizes=(4,),
    actor_batches=(1, 4),
    preset="smoke",
    repeats=1,
    warmup=1,
    min_repeat_s=0.0,
    train_iterations=1,
    matmul_size=128,
    threads=1,
    mujoco_sizes=(4,),
    terrain_levels=(0.0,),
    terrain_layouts=1,
    runner_depth_scale=1,
)
"""Every family at smoke size: ~35 s on 2 busy cores, most of it the whole iteration."""

MAY_BE_ZERO = {"env_resets_per_step"}
"""Counts that are 0 when nothing happened (no episode ended in the few smoke steps)."""


@pytest.fixture(scope="module")
def tiny() -> dict:
    import torch

    threads = torch.get_num_threads()
    res = run_benchmarks(TINY)
    assert torch.get_num_threads() == threads  # the run's thread setting does not leak
    return res


def _positive(x) -> bool:
    return isinstance(x, float) and math.isfinite(x) and x > 0


def test_tiny_run_has_every_key_with_its_structure(tiny):
    assert set(tiny) == set(FIGURES) | {"meta", "targets"}
    sizes = {"batch": {"1", "4"}, "matrix side": {"128"}, "N": {"4"}, "level %": {"0"},
             "tiles": {"4"}}  # fmt: skip
    sizes_of = {"runner": {"1"}}  # the robot's batch only
    noted = " ".join(tiny["meta"]["notes"])
    for key, fig in FIGURES.items():
        if fig.nested:
            assert set(tiny[key]) == set(fig.nested)
            leaves = list(tiny[key].values())
        else:
            leaves = [tiny[key]]
        expected = sizes_of.get(fig.family, sizes[fig.keyed_by])
        for leaf in leaves:
            assert set(leaf) == expected, key
            for v in leaf.values():  # a number, or None where a note says why (a backend absent)
                if v is None:
                    assert key in noted, (key, noted)
                elif key in MAY_BE_ZERO:
                    assert v >= 0, (key, leaf)
                else:
                    assert _positive(v), (key, leaf)
    assert set(FIGURES["depth_rays_per_s"].nested) == set(DEPTH_BACKENDS)
    assert set(FIGURES["terrain_generate_ms"].nested) == set(TERRAIN_KINDS)
    validate_results(tiny)
    meta = tiny["meta"]
    assert meta["machine"]["torch_threads"] == 1 and meta["depth_threads"] >= 1
    assert meta["sizes"] == [4] and meta["preset"] == "smoke"
    assert meta["machine"]["cpu_count"] >= 1 and meta["machine"]["cpu_model"]


def test_tiny_run_figures_are_consistent(tiny):
    n, steps = 4, get_train_config("smoke").ppo.num_steps
    # whole iteration: samples = T * N per iteration
    assert tiny["train_samples_per_s"]["4"] == pytest.approx(steps * n / tiny["iteration_s"]["4"])
    assert 0.0 < tiny["env_fraction"]["4"] < 1.0
    assert tiny["train_rollout_s"]["4"] + tiny["train_update_s"]["4"] <= tiny["iteration_s"]["4"]
    # MFU = FLOPs/sample * samples/s / matmul rate
    mfu = (
        tiny["update_mflop_per_sample"]["4"] * 1e6 * tiny["update_samples_per_s"]["4"]
        / (tiny["matmul_gflops"]["128"] * 1e9)
    )  # fmt: skip
    assert tiny["update_mfu"]["4"] == pytest.approx(mfu, rel=1e-9)
    assert tiny["update_mfu"]["4"] < 1.5  # a real model does not beat a dense matmul
    # the extrusion caster is the Warp reference on guide terrain (issue 10: >= 99.5 % within 1 cm)
    assert tiny["depth_extrusion_within_1cm_pct"]["4"] >= 99.5
    # targets are defined at N = 256, not measured here
    assert {t["met"] for t in tiny["targets"].values()} == {None}


def test_json_round_trip(tiny, tmp_path):
    path = save_results(tiny, tmp_path / "sub" / "bench.json")
    back = load_results(path)
    assert back == tiny
    text = format_table(back)
    for key in FIGURES:
        assert key in text
    assert "targets" in text and "machine:" in text
    assert "columns: level %" in text and "columns: tiles" in text  # their own blocks


def test_unknown_only_key_lists_valid_keys():
    with pytest.raises(ConfigError) as err:
        run_benchmarks(BenchConfig(only=("env_steps_per_s", "bogus_key")))
    msg = str(err.value)
    assert "bogus_key" in msg
    for key in FIGURES:
        assert key in msg


def test_cli_unknown_only_key(capsys):
    from guide.cli.main import main

    assert main(["bench", "--only", "nope"]) == 2
    err = capsys.readouterr().err
    assert "nope" in err and "env_steps_per_s" in err


def test_cli_only_subset_writes_json(tmp_path, capsys):
    from guide.cli.bench import main

    out = tmp_path / "b.json"
    argv = ["--only", "env_steps_per_s", "locomotion_substeps_per_s", "--sizes", "4",
            "--preset", "smoke", "--repeats", "1", "--threads", "1", "--json", str(out)]  # fmt: skip
    assert main(argv) == 0
    res = load_results(out)
    assert set(res) == {"meta", "targets", "env_steps_per_s", "locomotion_substeps_per_s"}
    assert _positive(res["env_steps_per_s"]["4"])
    assert "env_steps_per_s" in capsys.readouterr().out


def test_cli_rejects_bad_sizes():
    from guide.cli.bench import main

    with pytest.raises(ConfigError, match=r"sizes must be positive ints, got \(64, -1\)"):
        main(["--sizes", "64", "-1"])
    with pytest.raises(SystemExit):  # tyro: lists are separate words, exit 2
        main(["--sizes", "64,256"])


def test_time_call_median_on_a_fake_clock(monkeypatch):
    clock = [0.0]
    durations = iter([5.0, 1.0, 3.0, 2.0] + [1.0] * 20)  # warm-up call, then repeats

    def fn():
        clock[0] += next(durations)

    monkeypatch.setattr(harness.time, "perf_counter", lambda: clock[0])
    t = time_call(fn, repeats=3, warmup=1, min_repeat_s=0.0)
    assert t.per_call_s == (1.0, 3.0, 2.0)
    assert t.median_s == 2.0 and t.calls == 3 and t.spread == 3.0
    # a repeat loops until it lasted min_repeat_s: 1 s calls, 2.5 s minimum -> 3 calls each
    t = time_call(fn, repeats=2, warmup=0, min_repeat_s=2.5)
    assert t.per_call_s == (1.0, 1.0) and t.calls == 6


def test_validate_results_rejects_bad_structure(tiny):
    base = {"meta": {}, "targets": {}}
    validate_results({**base, "env_steps_per_s": {"64": 1.0, "256": None}})
    bad = [
        {**base, "env_steps_per_s": {64: 1.0}},
        {**base, "env_steps_per_s": {"64": float("nan")}},
        {**base, "env_steps_per_s": {"sixty": 1.0}},
        {**base, "no_such_figure": {"64": 1.0}},
        {**base, "depth_rays_per_s": {"warp": {"64": 1.0}}},
        {"targets": {}, "env_steps_per_s": {"64": 1.0}},
    ]
    for res in bad:
        with pytest.raises(ValueError):
            validate_results(res)


def test_evaluate_targets():
    res = {"env_steps_per_s": {"256": 2500.0}, "update_mfu": {"256": 0.1}, "env_fraction": {}}
    t = evaluate_targets(res)
    assert t["env_steps_per_s"]["met"] is True
    assert t["update_mfu"]["met"] is False and t["update_mfu"]["target"] == 0.30
    assert t["env_fraction"]["met"] is None and t["env_fraction"]["op"] == "<="


def test_bench_config_validation():
    for kw in ({"sizes": ()}, {"sizes": (0,)}, {"repeats": 0}, {"device": "tpu"},
               {"train_sizes": (-4,)}, {"matmul_size": 2}, {"mujoco_sizes": (0,)},
               {"terrain_levels": (1.5,)}, {"terrain_levels": ()}, {"terrain_layouts": 0},
               {"runner_depth_scale": 0}):  # fmt: skip
        with pytest.raises(ConfigError):
            BenchConfig(**kw)
    assert BenchConfig(sizes=(8,)).resolved_train_sizes == (8,)
    assert BenchConfig(sizes=(8,), train_sizes=(2,)).resolved_train_sizes == (2,)


def test_peak_memory_sees_an_allocation():
    mem = PeakMemory("cpu")
    mem.reset()
    before = mem.peak_mb()
    block = np.ones(200 * 2**20 // 8)  # 200 MB, touched
    peak = mem.peak_mb()
    del block
    assert peak - before >= 150 or mem.method == "cpu_ru_maxrss_lifetime"
    assert peak >= before


def test_reencode_wrapper_routes_to_the_reference_path():
    import torch

    from guide.bench.actor import synthetic_obs
    from guide.bench.update import ReencodeDepth
    from guide.contracts import observation_shapes
    from guide.workflows.factory import build_model

    cfg = get_train_config("smoke")
    shapes = observation_shapes(cfg.env)
    torch.manual_seed(0)
    model = build_model(cfg, shapes, ("sparse", "dense"))
    wrapped = ReencodeDepth(model)
    assert [id(p) for p in wrapped.parameters()] == [id(p) for p in model.parameters()]
    gen = torch.Generator().manual_seed(0)
    obs = synthetic_obs(shapes, (3, 2), torch.device("cpu"), gen)
    done = torch.zeros(3, 2, dtype=torch.bool)
    actions = torch.zeros(3, 2, 3)
    state = model.initial_state(2, "cpu")
    with torch.no_grad():
        got = wrapped.evaluate(obs, state, done, actions).mean
        ref = model.evaluate(obs, state, done, actions, reencode_depth=True).mean
        fast = model.evaluate(obs, state, done, actions).mean
    assert torch.equal(got, ref)
    # random depth windows break the env's history contract, so the two paths must differ here
    assert not torch.allclose(fast, ref)


def test_run_all_default_path():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "run_all.py"
    spec = importlib.util.spec_from_file_location("run_all", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.default_path([]).name.endswith(".json")
    assert mod.default_path(["--quick", "--device", "cuda"]).stem.endswith("-quick-cuda")
    assert mod.default_path([]).parent.name == "results"
