"""The README's two set-up commands stay true: CI runs exactly its test command."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def readme_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    head = text.split("## ", 1)[0]  # the opening, before the first section
    return [line.strip() for line in head.splitlines() if re.match(r"^ {4}\S", line)]


def test_readme_opens_with_main_job_and_test_commands():
    cmds = readme_commands()
    assert len(cmds) == 2, cmds
    main_job, tests = cmds
    assert "pip install" in main_job and "emsmpc " in main_job
    assert "pip install" in tests and "pytest" in tests


def test_ci_runs_exactly_the_readme_test_command():
    ci = (ROOT / ".ci" / "run").read_text()
    assert readme_commands()[1] in ci.splitlines()


def _blocks(kind: str) -> list[str]:
    """The README's fenced code blocks of one language."""
    text = (ROOT / "README.md").read_text()
    return re.findall(rf"```{kind}\n(.*?)```", text, re.S)


def test_readme_has_the_model_snippet_and_the_user_loop():
    code = _blocks("python")
    assert any("em.LowerLimb" in c and "jacobian" in c for c in code)
    assert any("ctrl.step(" in c and "em.Measurement" in c for c in code)
    assert any("em.ImuJointAngles" in c and "angles.update(" in c for c in code)


@pytest.mark.parametrize("index", range(len(_blocks("python"))))
def test_readme_python_snippets_run(index, tmp_path, monkeypatch):
    """Each snippet runs as a new user would run it, from the repository root (the
    files it names are the shipped ones); its numbers are checked where it prints."""
    monkeypatch.chdir(ROOT)
    namespace: dict = {}
    exec(compile(_blocks("python")[index], f"README snippet {index}", "exec"), namespace)
    if "angles" in namespace:  # the IMU snippet: seated-leg exercise, first frames seated
        q = np.degrees(namespace["meas"].q)
        assert np.abs(q - [90.0, 0.0, 0.0, 90.0, 0.0]).max() < 5.0, q
        assert namespace["angles"].last.rms_error_deg < 5.0
    elif "leg" in namespace:  # the model snippet: numpy arrays of the documented shapes
        assert namespace["D"].shape == (5, 5) and namespace["J"].shape == (6, 5)
        assert isinstance(namespace["qdd"], np.ndarray) and namespace["qdd"].shape == (5,)
        assert namespace["xml"].startswith("<?xml")
    if "ctrl" in namespace:  # the user loop: it tracked the first second of K1
        plant, problem = namespace["plant"], namespace["problem"]
        q_ref = problem.reference(plant.t)[0]
        assert abs(float(np.degrees(plant.q - q_ref)[0])) < 3.0


def test_readme_subject_file_loads(tmp_path):
    from emsmpc.io.subject_files import load_subject

    (toml,) = _blocks("toml")
    path = tmp_path / "s01.toml"
    path.write_text(toml)
    s = load_subject(path)
    assert s.name == "s01" and set(s.electrodes) == {"knee_extensors", "knee_flexors"}
    assert s.muscle_parameters()["knee_extensors"].T_max_able == 180.0
    assert [(c.name, c.group) for c in s.emg] == [("vastus_lateralis", "knee_extensors")]


def test_readme_command_lines_parse():
    """Every command line shown in the README is one the command line accepts."""
    from emsmpc.cli import build_parser

    text = (ROOT / "README.md").read_text()
    lines = [ln.strip() for ln in text.splitlines() if re.match(r"^ {4}emsmpc ", ln)]
    lines += re.findall(r"`(emsmpc [a-z][^`<]*)`", text)  # the inline ones, not templates
    assert len(lines) >= 8
    for line in lines:
        build_parser().parse_args(line.split()[1:])


def test_readme_cites_no_file_outside_the_repository():
    text = (ROOT / "README.md").read_text()
    for link in re.findall(r"\]\(([^)#]+)", text):
        if not link.startswith("http"):
            assert (ROOT / link).exists(), link
