"""``guide gait``: the walking plot and its data."""

from __future__ import annotations

import numpy as np
import pytest

from guide.cli import gait
from guide.config.base import ConfigError


def test_simulate_gait_shapes_and_trot(tmp_path):
    data = gait.simulate_gait(1.5, (0.8, 0.0, 0.0), stand=0.3, seed=0)
    s = data["t"].shape[0]
    assert s == round(1.8 / 0.005)
    assert data["q"].shape == (s, 12) and data["contacts"].shape == (s, 4)
    np.testing.assert_allclose(np.diff(data["t"]), 0.005, atol=1e-5)
    standing = data["t"] <= 0.3
    assert data["contacts"][standing].all()
    late = data["t"] > 1.0
    c = data["contacts"][late]
    assert (c[:, 0] == c[:, 3]).all() and (c[:, 1] == c[:, 2]).all()  # diagonal pairs
    assert (c[:, 0] != c[:, 1]).mean() > 0.9
    assert abs(data["vel"][late, 0].mean() - 0.8) < 0.15


def test_gait_cli_writes_png(tmp_path):
    out = tmp_path / "gait.png"
    assert gait.main(["--out", str(out), "--seconds", "1", "--vx", "0.6", "--wz", "0.3"]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ConfigError, match="--vx 3.0 is outside the Lite3 range"):
        gait.main(["--out", str(out), "--vx", "3.0"])
