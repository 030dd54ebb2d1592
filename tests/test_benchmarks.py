"""The benchmark scripts run in quick mode so they cannot rot (no timing assertions)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_model_eval_quick(tmp_path):
    res = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "model_eval.py"), "--quick", "--out",
         str(tmp_path)],
        capture_output=True, text=True, timeout=600,
    )
    assert res.returncode == 0, res.stderr
    data = json.loads((tmp_path / "model_eval_quick.json").read_text())
    variants = {(v["solve_method"], v["bias_method"]) for v in data["variants"]}
    assert ("ldl", "rnea") in variants and ("ldl", "lagrange") in variants
    for v in data["variants"]:
        assert v["fd_us"]["vm"]["median"] > 0 and v["jacobian_us"]["vm"]["n"] > 0
    assert (tmp_path / "model_eval_quick.md").read_text().startswith("# Leg model")
