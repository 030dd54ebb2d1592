"""benchmarks/scaling.py runs in quick mode and writes its JSON, markdown and plot.

No timing assertions: the figures only have to exist and be finite."""

from __future__ import annotations

import math

import pytest
from helpers import run_quick

#: Each runs a benchmark script end to end (seconds to tens of seconds).
pytestmark = pytest.mark.slow

PHASES = ("solve_ms", "prep_ms", "feedback_ms")
QUANTILES = ("min", "median", "p90", "p99", "max")


def test_scaling_quick(tmp_path):
    data = run_quick("scaling", tmp_path)
    assert data["quick"] and data["machine_info"]["casadi"] and data["versions"]["osqp"]
    assert data["failed_cases"] == []
    rows = {(c["series"], c["problem"], c["N"]): c for c in data["cases"]}
    assert set(rows) == {("horizon", "K1", 5), ("horizon", "K1", 10), ("size", "L2", 25)}
    for c in rows.values():
        assert "error" not in c, c.get("error")
        assert c["steps"] == 5 and c["controller"] == "rti-osqp"
        assert c["imported_snapshot"], c["package_path"]
        numbers = [c[p][q] for p in PHASES for q in QUANTILES]
        numbers += [*c["warmup_step_ms"].values(), c["controller_build_s"],
                    c["problem_build_s"], *c["rmse_deg"].values()]
        assert all(math.isfinite(v) and v >= 0 for v in numbers), c["problem"]
        assert c["solve_ms"]["min"] <= c["solve_ms"]["median"] <= c["solve_ms"]["max"]
        assert c["nlp_variables"] > 0 and c["nx"] == 4 * c["n_free_joints"]
        assert c["qp_variables"] is None or c["qp_variables"] > 0
    assert rows[("size", "L2", 25)]["free_joints"] == ["knee_flexion", "ankle_dorsiflexion"]
    assert rows[("size", "L2", 25)]["nu"] == 4
    fit = data["horizon_fits"]["K1"]
    assert fit["N"] == [5, 10] and fit["ratio"]["linear_ratio"] == 2
    assert all(math.isfinite(fit[p][k]) for p in ("solve", "prep", "feedback")
               for k in ("slope_ms_per_stage", "intercept_ms"))
    assert math.isfinite(fit["ratio"]["solve_median_ratio"])
    assert (tmp_path / "scaling_quick.md").read_text().startswith("# RTI step time")
    png = tmp_path / "scaling_quick.png"
    assert png.exists() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
