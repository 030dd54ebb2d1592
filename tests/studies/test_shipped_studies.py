"""The shipped study files load, expand as documented and draw the documented people."""

from __future__ import annotations

from helpers import ROOT

from emsmpc.studies import load_study

STUDIES = ROOT / "examples" / "studies"


def test_the_reachability_example_is_k1_and_l5_over_20_generated_subjects():
    study = load_study(STUDIES / "reachability.toml")
    assert study.run == ("check",) and len(study.cells) == 40
    assert [e.name for e in study.exercises] == ["K1", "L5"]
    women = [s for s in study.subjects if s.sex == "female"]
    men = [s for s in study.subjects if s.sex == "male"]
    assert len(women) == len(men) == 10
    assert all(45 <= s.mass <= 95 and 1.50 <= s.height <= 1.80 for s in women)
    assert all(55 <= s.mass <= 120 and 1.60 <= s.height <= 1.95 for s in men)
    assert all(0.25 <= s.fes_fraction <= 0.45 for s in study.subjects)
    assert len({c.key for c in study.cells}) == 40


def test_the_effort_weight_example_crosses_r_with_three_subjects():
    study = load_study(STUDIES / "effort_weight.toml")
    assert study.run == ("simulate",) and len(study.cells) == 9
    assert [c.settings["R"] for c in study.cells[::3]] == [0.1, 1.0, 10.0]
    assert {c.settings["duration"] for c in study.cells} == {8.0}
    assert study.outputs.plot_x == "charge_uC"
