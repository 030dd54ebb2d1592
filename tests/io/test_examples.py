"""The shipped examples (examples/) do what they are meant for.

:data:`MEANT_FOR` says which reference problems each example file is meant for. Every
file under examples/ must be in it (or be one of :data:`DOCUMENTS`), so that a new
example cannot be shipped untested. For every pair (exercise file, subject file) of a
problem, with the problem's built-in exercise and the default subject standing in for a
missing file, the files load, the problem accepts them, and the static reachability check
passes: no joint beyond the 20 %-weaker plant's capacity, the thigh never driven into the
seat; ``emsmpc check`` exits 0 on it.
"""

from __future__ import annotations

import functools
import itertools
from pathlib import Path

import pytest

from emsmpc.cli import main
from emsmpc.io.opensim import load_reference
from emsmpc.io.subject_files import load_subject
from emsmpc.ocp.problems import PROBLEMS, Problem
from emsmpc.ocp.reachability import check_reachability

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples"

#: Every example file (path under examples/) and the problems it is meant for.
MEANT_FOR: dict[str, tuple[str, ...]] = {
    "exercises/knee_extension.csv": ("K1",),
    "exercises/seated_leg.mot": ("L5",),
    # Both subjects carry electrodes on the knee groups only: K1's muscles.
    "subjects/reference_male.toml": ("K1",),
    "subjects/example_female.toml": ("K1",),
}
#: IMU recordings (OpenSense orientation files) and what they are for; ``emsmpc ik`` on
#: them is tested in tests/cli/test_ik_cli.py.
IMU_FILES: dict[str, str] = {
    "imu/seated_leg_orientations.sto": "emsmpc ik --orientations",
    "imu/seated_static.sto": "--calibration examples/imu/seated_static.sto",
    "imu/make_recording.py": "python examples/imu/make_recording.py",
}
#: The EMG example (a synthetic recording, its pulses, the subject with the [emg] table,
#: the script that made them) and how each is used; ``emsmpc emg`` on it is tested in
#: tests/cli/test_emg_cli.py.
EMG_FILES: dict[str, str] = {
    "emg/recording.csv": "emsmpc emg --file examples/emg/recording.csv",
    "emg/subject.toml": "--subject examples/emg/subject.toml",
    "emg/pulses.csv": "--pulses examples/emg/pulses.csv",
    "emg/make_recording.py": "python examples/emg/make_recording.py",
}
#: The study files (emsmpc study) and the command that runs each; loading and running
#: studies is tested in tests/studies.
STUDY_FILES: dict[str, str] = {
    "studies/reachability.toml": "emsmpc study examples/studies/reachability.toml",
    "studies/effort_weight.toml": "emsmpc study examples/studies/effort_weight.toml",
}
#: Files under examples/ that are documentation, not examples.
DOCUMENTS: tuple[str, ...] = ("README.md",)
#: The folders of the two kinds of example.
KINDS: tuple[str, ...] = ("exercises", "subjects")
#: The smallest worst-joint margin (checked, 20 %-weaker strength) a shipped example may
#: have: comfortably reachable, so that a small change of the model does not tip it over.
MIN_MARGIN = 0.2


def _of_kind(kind: str, problem: str) -> list[str]:
    return [f for f, meant in MEANT_FOR.items() if f.startswith(f"{kind}/") and problem in meant]


def _pairs() -> list[tuple[str, str | None, str | None]]:
    """(problem, exercise file or None, subject file or None): every shipped file of a
    problem with every other file (or the built-in default) of that problem."""
    out = []
    for problem in sorted({p for meant in MEANT_FOR.values() for p in meant}):
        exercises = [None, *_of_kind("exercises", problem)]
        subjects = [None, *_of_kind("subjects", problem)]
        out += [(problem, e, s) for e, s in itertools.product(exercises, subjects)
                if (e, s) != (None, None)]
    return out


PAIRS = _pairs()


def _pair_id(pair: tuple[str, str | None, str | None]) -> str:
    problem, exercise, subject = pair
    return "-".join([problem, Path(exercise or "built-in").stem,
                     Path(subject or "default").stem])


def _shipped() -> list[str]:
    return sorted(p.relative_to(EXAMPLES).as_posix() for p in EXAMPLES.rglob("*")
                  if p.is_file())


# -- the table -------------------------------------------------------------------------------


def test_every_file_under_examples_is_in_the_table():
    unlisted = [f for f in _shipped()
                if f not in MEANT_FOR and f not in DOCUMENTS and f not in IMU_FILES
                and f not in EMG_FILES and f not in STUDY_FILES]
    assert not unlisted, (
        f"examples/ ships {unlisted} without saying which problems they are meant for: add "
        "them to MEANT_FOR in tests/io/test_examples.py (and to examples/README.md)"
    )


def test_the_table_lists_only_shipped_files_of_known_kinds_and_problems():
    shipped = set(_shipped())
    for name, meant in MEANT_FOR.items():
        assert name in shipped, f"{name} is in MEANT_FOR but not under examples/"
        assert name.split("/", 1)[0] in KINDS, f"{name}: examples live in {list(KINDS)}"
        assert meant and set(meant) <= set(PROBLEMS), (name, meant, sorted(PROBLEMS))
    assert set(DOCUMENTS) <= shipped


def test_every_example_is_checked_in_at_least_one_pair():
    used = {f for _, e, s in PAIRS for f in (e, s) if f is not None}
    assert used == set(MEANT_FOR)


def _command(problem: str, exercise: str | None, subject: str | None) -> str:
    words = ["emsmpc check", f"--problem {problem}"]
    if exercise:
        words.append(f"--exercise examples/{exercise}")
    if subject:
        words.append(f"--subject examples/{subject}")
    return " ".join(words)


@pytest.mark.parametrize("files", [IMU_FILES, EMG_FILES, STUDY_FILES],
                         ids=["imu", "emg", "studies"])
def test_readme_describes_the_sensor_files_and_how_to_use_them(files):
    text = (EXAMPLES / "README.md").read_text()
    for name, command in files.items():
        assert name in set(_shipped()), name
        assert f"`{name}`" in text, f"examples/README.md does not describe {name}"
        assert command in text, f"examples/README.md does not show {command!r}"


def test_readme_names_every_example_its_problems_and_the_command_to_try_it():
    text = (EXAMPLES / "README.md").read_text()
    for name, meant in MEANT_FOR.items():
        assert f"`{name}`" in text, f"examples/README.md does not describe {name}"
        for problem in meant:
            ones = [p for p in PAIRS if p[0] == problem and name in p[1:]]
            assert any(_command(*p) in text for p in ones), (
                f"examples/README.md gives no command for {name} with {problem}, e.g. "
                f"{_command(*ones[0])}"
            )


# -- every pair loads and is reachable -------------------------------------------------------


@functools.cache
def _free_joints(problem: str) -> tuple[str, ...]:
    return PROBLEMS[problem]().model.free_joints


def _problem(problem: str, exercise: str | None, subject: str | None) -> Problem:
    """The problem with the example files, loaded as ``emsmpc check`` loads them."""
    subj = load_subject(EXAMPLES / subject) if subject else None
    if exercise is None:
        return PROBLEMS[problem](subj)
    reference = load_reference(EXAMPLES / exercise, _free_joints(problem))
    assert reference.joint_names == _free_joints(problem)
    return PROBLEMS[problem](subj, reference=reference)


@pytest.mark.parametrize("pair", PAIRS, ids=_pair_id)
def test_example_loads_and_is_reachable(pair):
    problem = _problem(*pair)
    report = check_reachability(problem)
    margins = {j.joint: round(100 * j.worst_margin, 1) for j in report.joints}
    assert report.reachable and report.reachable_nominal, (pair, margins)
    assert not report.thigh_into_seat, (pair, report.max_seat_penetration)
    worst = min(report.joints, key=lambda j: j.worst_margin)
    assert worst.worst_margin >= MIN_MARGIN, (
        f"{_pair_id(pair)}: {worst.joint} has only {100 * worst.worst_margin:.1f} % margin "
        f"(at t = {worst.time:.2f} s, {worst.q_deg:.1f} deg); shipped examples need "
        f"{100 * MIN_MARGIN:g} %: {margins}"
    )
    assert report.strength_scale == pytest.approx(0.8)


@pytest.mark.parametrize("pair", PAIRS, ids=_pair_id)
def test_emsmpc_check_exits_0(pair, tmp_path, capsys):
    problem, exercise, subject = pair
    argv = ["check", "--problem", problem, "--out", str(tmp_path)]
    if exercise:
        argv += ["--exercise", str(EXAMPLES / exercise)]
    if subject:
        argv += ["--subject", str(EXAMPLES / subject)]
    code = main(argv)
    out = capsys.readouterr()
    assert code == 0, out.out + out.err
    assert "verdict: reachable" in out.out
    assert (tmp_path / "reachability.json").is_file()
