import numpy as np
import pytest

from guide.config.base import ConfigError
from guide.config.eval import SETTINGS, EvalConfig, get_setting, layout_seeds
from guide.eval import anchor_table, main_table, summarize, wilson_interval


def _log():
    # four episodes: two successes (5 s, 7 s), a timeout and a fall at 12 s (counted at 60 s)
    return {
        "success": np.array([True, True, False, False]),
        "duration_s": np.array([5.0, 7.0, 60.0, 12.0]),
        "collided": np.array([False, True, False, True]),
        "final_distance": np.array([0.1, 0.15, 3.0, 2.0]),
        "path_length": np.array([4.0, 6.0, 20.0, 3.0]),
        "steps": np.array([50, 70, 600, 120]),
        "err_target_sum": np.array([10.0, 14.0, 120.0, 24.0]),
        "err_spawn_sum": np.array([5.0, 7.0, 60.0, 12.0]),
        "err_vel_sum": np.array([1.0, 1.4, 12.0, 2.4]),
        "fd": np.array([0.3, 0.1, np.nan, 2.0]),
        "layout": np.array([0, 0, 1, 1]),
    }


def test_summarize_hand_computed():
    m = summarize(_log())
    assert m["sr"] == pytest.approx(50.0)
    assert m["at_s"] == pytest.approx((5 + 7 + 60 + 60) / 4)
    assert m["cr"] == pytest.approx(50.0)
    assert m["mte_target_m"] == pytest.approx(168.0 / 840)
    assert m["mte_spawn_m"] == pytest.approx(84.0 / 840)
    assert m["mte_velocity_mps"] == pytest.approx(16.8 / 840)
    assert m["fd_m"] == pytest.approx((0.3 + 0.1 + 2.0) / 3)
    assert m["episodes"] == 4 and m["layouts"] == 2
    lo, hi = m["sr_ci"]
    assert lo < 50.0 < hi


def test_absent_metrics_are_none():
    log = {k: v for k, v in _log().items() if not k.startswith("err") and k != "fd"}
    m = summarize(log)
    assert m["mte_target_m"] is None and m["fd_m"] is None


def test_wilson_interval_known_values():
    lo, hi = wilson_interval(50, 100)
    assert lo == pytest.approx(0.4038, abs=1e-3) and hi == pytest.approx(0.5962, abs=1e-3)
    lo, hi = wilson_interval(100, 100)
    assert hi == pytest.approx(1.0) and lo == pytest.approx(0.963, abs=1e-3)


def test_malformed_log_rejected():
    log = _log()
    del log["steps"]
    with pytest.raises(ValueError, match="steps"):
        summarize(log)
    log = _log()
    log["success"] = log["success"][:3]
    with pytest.raises(ValueError, match="equal length"):
        summarize(log)


def test_tables_have_paper_layout():
    m = summarize(_log())
    results = {"GUIDE (Full)": {s: m for s in SETTINGS}}
    t1 = main_table(results)
    lines = t1.splitlines()
    assert lines[0].count("|") == 1 + 1 + 12  # policy column + 4 settings x 3 metrics
    assert "| GUIDE (Full) | 50.0 | 33.00 | 50.0 |" in t1
    t2 = anchor_table(results)
    assert "0.20 | 0.10 | 0.02" in t2


def test_settings_and_seeds():
    with pytest.raises(ConfigError, match="valid settings"):
        get_setting("maze-medium")
    cfg = EvalConfig(layouts=50)
    seeds = {s: layout_seeds(get_setting(s), cfg) for s in SETTINGS}
    flat = [x for v in seeds.values() for x in v]
    assert len(set(flat)) == 200
    assert layout_seeds(get_setting("maze-hard"), cfg) == seeds["maze-hard"]
    assert min(flat) >= 1_000_000_000
