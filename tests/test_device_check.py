"""The device check's dry run: ``scripts/device_check.sh --device cpu --quick`` end to end."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_device_check_dry_run(tmp_path):
    res = subprocess.run(
        ["bash", str(ROOT / "scripts" / "device_check.sh"), "--device", "cpu", "--quick",
         str(tmp_path)],
        capture_output=True, text=True, timeout=600, cwd=ROOT,
    )  # fmt: skip
    log = (tmp_path / "device_check.log").read_text() if (tmp_path / "device_check.log").exists() else ""
    assert res.returncode == 0, res.stderr[-2000:] + log[-3000:]
    summary = json.loads((tmp_path / "device_check.json").read_text())
    rcs = {s["step"]: s["rc"] for s in summary["steps"]}
    assert rcs == {"install": 0, "tests": 0, "matmul": 0, "bench": 0, "train": 0}, log[-3000:]
    assert summary["bench"]["env_steps_per_s"] and summary["matmul"]["matmul_bf16_tflops"] > 0
    assert summary["train"]["iterations"] >= 1 and summary["train"]["tensorboard_files"] >= 1
