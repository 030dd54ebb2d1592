"""``emsmpc study``: a study file run from the command line, resumed, and refused."""

from __future__ import annotations

from emsmpc.cli import main
from emsmpc.studies import read_csv_table

STUDY = """
[study]
name = "cli"
run = ["check"]
[subjects]
files = ["{subject}"]
[subjects.generated]
seed = 1
[subjects.generated.male]
count = 1
body_mass_kg = [70.0, 80.0]
height_m = [1.70, 1.80]
[exercises]
problems = ["K1"]
[settings]
strength_scale = [0.8, 0.2]
"""


def test_study_runs_sequentially_and_resumes(tmp_path, capsys):
    from helpers import ROOT

    subject = ROOT / "examples" / "subjects" / "example_female.toml"
    path = tmp_path / "cli.toml"
    path.write_text(STUDY.format(subject=subject))
    out = tmp_path / "out"
    assert main(["study", str(path), "--out", str(out), "--workers", "0"]) == 0
    text = capsys.readouterr()
    assert "study cli: 4 cells" in text.out and "4 run now, 0 already done" in text.out
    assert "4/4 cells" in text.err  # the progress line
    table = read_csv_table(out / "results.csv")
    assert [r["subject"] for r in table] == ["example_female", "m01"] * 2
    assert [r["setting.strength_scale"] for r in table] == ["0.8", "0.8", "0.2", "0.2"]
    # a fifth of the strength cannot lift the shank: those rows are failed, with why
    assert [r["status"] for r in table] == ["ok", "ok", "failed", "failed"]
    assert all(float(r["margin_min"]) < 0 for r in table[2:])
    assert table[2]["error"].startswith("not reachable at strength x0.2")
    assert (out / "summary.png").stat().st_size > 10_000
    assert main(["study", str(path), "--out", str(out), "--workers", "0"]) == 0
    assert "0 run now, 4 already done" in capsys.readouterr().out


def test_a_bad_study_file_exits_2_with_one_line(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text(STUDY.format(subject="x.toml").replace("strength_scale", "strenght"))
    assert main(["study", str(path), "--workers", "0", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bad.toml" in err[0] and "subjects.files[0]" in err[0], err
