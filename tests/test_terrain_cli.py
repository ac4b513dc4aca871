"""``guide terrain`` CLI: PNG output, depth-pipeline hook, clear errors."""

from __future__ import annotations

import sys
import types

import numpy as np

from guide.cli.terrain import main
from guide.terrain import generate_layout


def test_cli_writes_png(tmp_path, capsys):
    out = tmp_path / "maze.png"
    assert main(["--kind", "maze", "--level", "1", "--seed", "3", "--png", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = capsys.readouterr().out
    assert "maze level 1 seed 3, maze 8x8" in text and "geodesic" in text


def test_cli_bad_input(capsys):
    assert main(["--kind", "maze", "--level", "1.5", "--seed", "0"]) == 2
    assert "level must be in [0, 1]" in capsys.readouterr().out
    args = ["--kind", "cluttered", "--level", "0", "--min-dist", "90", "--max-dist", "99"]
    assert main(args) == 2
    assert "cannot sample spawn/goal" in capsys.readouterr().out


def test_cli_depth_png_calls_sensors_viz(tmp_path, monkeypatch, capsys):
    calls = []
    fake = types.ModuleType("guide.sensors.viz")
    fake.save_depth_pipeline = lambda layout, pose, path: calls.append((layout, pose, path))
    monkeypatch.setitem(sys.modules, "guide.sensors.viz", fake)
    out = str(tmp_path / "d.png")
    assert main(["--kind", "maze", "--level", "0", "--seed", "1", "--depth-png", out]) == 0
    ((layout, pose, path),) = calls
    assert path == out and pose.shape == (3,)
    assert layout.same_as(generate_layout("maze", 0.0, 1))
    # The camera stands on a free cell and faces along the path (a finite yaw).
    assert layout.lookup(layout.free_mask(), pose[:2]) and np.isfinite(pose[2])


def test_cli_depth_png_missing_module(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "guide.sensors.viz", None)
    args = ["--kind", "maze", "--level", "0", "--depth-png", "x.png"]
    assert main(args) == 1
    assert "needs guide.sensors.viz.save_depth_pipeline" in capsys.readouterr().out


def test_guide_dispatcher_runs_terrain(tmp_path, capsys):
    from guide.cli.main import main as guide_main

    out = tmp_path / "c.png"
    args = ["terrain", "--kind", "cluttered", "--level", "0.5", "--seed", "2", "--png", str(out)]
    assert guide_main(args) == 0
    assert out.stat().st_size > 1000
