"""Tests of the benchmark families' own machinery: ``--only`` by family, absent optional
backends, the env-step stage clocks, the CPU attention FLOPs, the fresh-tile terrain calls.
(The smoke run of every figure is ``tests/test_bench.py``'s ``tiny`` fixture.)"""

from __future__ import annotations

import dataclasses
import sys

import pytest
import torch

from guide.bench import FAMILIES, FIGURES, BenchConfig, family_keys, resolve_only, run_benchmarks
from guide.config.base import ConfigError

SMALL = BenchConfig(sizes=(2,), actor_batches=(1,), preset="smoke", repeats=1, warmup=0,
                    min_repeat_s=0.0, threads=1, mujoco_sizes=(2,), terrain_levels=(0.0,),
                    terrain_layouts=1, runner_depth_scale=1)  # fmt: skip


def test_every_figure_belongs_to_a_family_and_only_takes_family_names():
    assert {f.family for f in FIGURES.values()} == set(FAMILIES)
    assert resolve_only(["terrain"]) == family_keys("terrain")
    assert len(family_keys("terrain")) == 7
    # a key and its family: each key once, in the order given
    keys = resolve_only(["env_steps_per_s", "env", "mujoco_steps_per_s"])
    assert keys[0] == "env_steps_per_s" and keys[-1] == "mujoco_steps_per_s"
    assert set(keys) == set(family_keys("env")) | {"mujoco_steps_per_s"}
    assert len(keys) == len(set(keys))
    assert resolve_only(["locomotion,terrain_world_s"]) == (*family_keys("locomotion"),
                                                           "terrain_world_s")  # fmt: skip
    with pytest.raises(ConfigError, match=r"'bogus'.*or a family: env, depth"):
        resolve_only(["bogus"])


def test_absent_backends_read_none_with_a_note(monkeypatch):
    monkeypatch.setitem(sys.modules, "mujoco", None)  # import mujoco -> ImportError
    monkeypatch.setitem(sys.modules, "onnxruntime", None)
    res = run_benchmarks(dataclasses.replace(SMALL, only=("mujoco", "runner")))
    assert set(res) == {"meta", "targets", *family_keys("mujoco"), *family_keys("runner")}
    for key in family_keys("mujoco"):
        assert res[key] == {"2": None}
    for key in family_keys("runner"):
        assert res[key] == {"1": None}
    notes = " ".join(res["meta"]["notes"])
    assert "mujoco does not import" in notes and "onnxruntime does not import" in notes
    assert all(k in notes for k in family_keys("mujoco") + family_keys("runner"))


def test_stage_clock_times_and_restores_methods():
    from guide.bench.env import stage_clock

    class Box:
        def run(self, x):
            return x + 1

        def own(self, x):
            return 2 * x

    box = Box()
    box.other = lambda x: -x  # an instance attribute must come back as it was
    original = box.other
    with stage_clock({"run": (box, "run"), "other": (box, "other")}, lambda: None) as sec:
        assert box.run(1) == 2 and box.other(3) == -3
        assert "run" in vars(box)
    assert sec["run"] > 0 and sec["other"] > 0
    assert "run" not in vars(box) and box.run(1) == 2  # the class's method again
    assert box.other is original


def test_env_breakdown_parts_fill_the_step():
    res = run_benchmarks(dataclasses.replace(SMALL, only=("env_locomotion_ms", "env_depth_ms",
                                                          "env_resets_ms", "env_rest_ms")))  # fmt: skip
    parts = [res[k]["2"] for k in ("env_locomotion_ms", "env_depth_ms", "env_resets_ms")]
    assert all(p > 0 for p in parts) and res["env_rest_ms"]["2"] > 0
    assert "env_steps_per_s" not in res  # only what was asked for


def test_update_flops_count_cpu_attention():
    from guide.bench.update import count_flops

    q = torch.randn(2, 4, 16, 8, requires_grad=True)

    def attention():
        torch.nn.functional.scaled_dot_product_attention(q, q, q).sum().backward()

    # forward: 2 matmuls of (16 x 8) @ (8 x 16) per head = 4 * 16 * 16 * 8 FLOPs x 8 heads
    assert count_flops(attention) >= 4 * 16 * 16 * 8 * 8


def test_fresh_tile_calls_pay_the_cache(monkeypatch):
    import guide.terrain.layout as layout_mod
    from guide.bench.harness import RunContext
    from guide.bench.terrain import tile_calls
    from guide.config.rl import get_train_config

    ctx = RunContext(SMALL, get_train_config("smoke"), torch.device("cpu"), {}, [])
    calls = tile_calls(ctx, "maze", 0.0)
    assert list(calls) == ["generate", "critic_map", "mesh", "distance_field_first",
                           "distance_field", "spawn_goal"]  # fmt: skip
    built = []
    real = layout_mod._grid.GridGraph
    monkeypatch.setattr(layout_mod._grid, "GridGraph", lambda *a: built.append(1) or real(*a))
    for _ in range(2):
        calls["distance_field_first"]()
    assert len(built) == 2  # a fresh tile builds its graph every time
    for name in ("distance_field", "spawn_goal", "mesh", "critic_map"):
        assert calls[name]() is not None
    assert len(built) == 2  # the cached calls reuse the warmed tiles' graphs
    layout = calls["generate"]()
    assert layout.kind == "maze" and layout.level == 0.0
