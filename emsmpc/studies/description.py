"""Study files (TOML): the axes of a study, validated, expanded into cells.

    from emsmpc.studies import load_study
    study = load_study("examples/studies/reachability.toml")
    len(study.cells), study.cells[0].key       # the cells and their stable hashes

A study crosses subjects, exercises, settings and seeds, and runs one action per cell
(``check``, ``optimize`` or ``simulate``, as the commands of the same names)::

    [study]
    name = "reachability"            # default: the file name
    run = ["check"]                  # any of check, optimize, simulate (one cell each)
    seeds = [0, 1]                   # simulate's sensor-noise seeds (default [0])

    [subjects]
    files = ["../subjects/example_female.toml"]   # subject files, relative to this file

    [subjects.generated]             # a generated population (emsmpc.studies.population)
    seed = 2026
    [subjects.generated.female]      # female and/or male; each of:
    count = 10                       # subjects of this sex
    body_mass_kg = [45.0, 90.0]      # kg, [min, max], drawn uniformly
    height_m = [1.50, 1.80]          # m, [min, max], drawn uniformly
    fes_fraction = [0.3, 0.5]        # optional: the stimulated share of T_max, all groups

    [exercises]
    problems = ["K1", "L5"]          # the problems' built-in exercises
    files = [{ problem = "K1", file = "../exercises/knee_extension.csv" }]

    [settings]                       # each key an axis: a list of values (or one value)
    strength_scale = [0.8, 1.0]      # a keyword of a problem, a controller or an action

    [outputs]
    table = "csv"                    # "csv", or "parquet" (needs pandas and pyarrow)
    cell_files = true                # each cell's JSON / NPZ files in cells/<hash>/
    cell_plots = false               # each cell's plots too (matplotlib; slow)
    summary_plot = true              # summary.png: plot_y against plot_x per exercise
    plot_x = "body_mass_kg"
    plot_y = "margin_min"            # default: margin_min for check, else rmse_deg_max

Settings: a keyword applies to the cells of the actions that take it (see
:data:`ACTION_KEYWORDS`); problem keywords (the factories' keywords and the fields of
:class:`~emsmpc.ocp.problems.ControllerSettings`, e.g. ``knee_target_deg``, ``N``,
``fatigue``) apply to every action. Cells that differ only in keywords their action
does not take are one cell. A problem keyword that one exercise's problem takes and
another's does not (``knee_target_deg`` on L5) makes that exercise's cells fail with
the problem's message: a row with its error, not a refused study.

Every error is a :class:`StudyError`, one line naming the study file, the key, the
value and what is allowed; values are checked when the file is loaded (subject and
exercise files read, problem keywords tried on each exercise's problem) so that a study
does not fail cell by cell for a typo.

Each cell has a stable key: the sha256 of a canonical JSON of its inputs (the action,
the subject, the exercise, the settings it takes, its seed; files by name and content
hash) and :data:`CELL_FORMAT`; results are stored under it, so re-running a study skips
the cells already done.
"""

from __future__ import annotations

import hashlib
import inspect
import itertools
import json
import os
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from emsmpc.checks import number
from emsmpc.errors import ConfigError, EmsmpcError
from emsmpc.ocp.problems import PROBLEMS, ControllerSettings
from emsmpc.ocp.qp.backends import qp_backend_names
from emsmpc.studies.population import (
    POPULATION_SEXES,
    GeneratedSubject,
    checked_table,
    generate_population,
)

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

#: Version of a cell's inputs as hashed; bump it when a cell's meaning changes, so that
#: old results are not taken for new ones.
CELL_FORMAT = 1

#: What a cell can run: the commands of the same names.
ACTIONS: tuple[str, ...] = ("check", "optimize", "simulate")

#: Top-level tables of a study file.
STUDY_SECTIONS: tuple[str, ...] = ("study", "subjects", "exercises", "settings", "outputs")
STUDY_KEYS: tuple[str, ...] = ("name", "run", "seeds")
SUBJECT_KEYS: tuple[str, ...] = ("files", "generated")
EXERCISE_KEYS: tuple[str, ...] = ("problems", "files")
EXERCISE_FILE_KEYS: tuple[str, ...] = ("problem", "file", "knee_sign", "name")
KNEE_SIGNS: tuple[str, ...] = ("auto", "1", "-1")
OUTPUT_KEYS: tuple[str, ...] = ("table", "cell_files", "cell_plots", "summary_plot", "plot_x",
                                "plot_y")
TABLE_FORMATS: tuple[str, ...] = ("csv", "parquet")

#: Choices of the action keywords that take one of a list.
CHOICES: dict[str, tuple[str, ...]] = {
    "transcription": ("ms", "collocation"),
    "solver": ("ipopt", "fatrop", "sqp"),
    "controller": ("rti", "nmpc"),
    "noise": ("nominal", "imu"),
    "sensing": ("joint", "imu"),
}
#: Keywords of each action beyond the problem's (units: s; the CLI's options of the
#: same names): check: the strength it checks against and its time step; optimize: the
#: horizon, transcription and NLP solver; simulate: the controller, its QP or NLP
#: solver, the sensor case, the sensing, the simulated time, the plant's delay, the
#: comfort and delay-estimation options and the controller's deadline per step.
ACTION_KEYWORDS: dict[str, tuple[str, ...]] = {
    "check": ("strength_scale", "resolution"),
    "optimize": ("duration", "transcription", "solver"),
    "simulate": ("controller", "qp", "solver", "noise", "sensing", "duration", "delay",
                 "reciprocal", "delay_estimation", "deadline_s"),
}
_BOOLEAN_KEYWORDS = ("reciprocal", "delay_estimation")
#: Number keywords: (unit, low, high, low_open).
_NUMBER_KEYWORDS: dict[str, tuple[str, float, float | None, bool]] = {
    "strength_scale": ("", 0.0, None, True),
    "resolution": ("s", 0.0, None, True),
    "duration": ("s", 0.0, 300.0, True),
    "delay": ("s", 0.0, 0.25, False),
    "deadline_s": ("s", 0.0, None, True),
}
#: Problem factory keywords that are objects, not data (set by the study's axes).
_NOT_SETTINGS = ("subject", "reference", "device")


class StudyError(ConfigError):
    """A study file is invalid: one line naming the file, the key, the value and what is
    allowed."""


def problem_keywords(problem: str) -> tuple[str, ...]:
    """The keywords the factory of ``problem`` ("K1", "L5") takes as settings: its own
    (e.g. ``knee_target_deg``, ``fatigue``) and every field of ControllerSettings."""
    sig = inspect.signature(PROBLEMS[problem])
    own = [n for n, p in sig.parameters.items()
           if p.kind is inspect.Parameter.KEYWORD_ONLY and n not in _NOT_SETTINGS]
    return (*own, *(f.name for f in fields(ControllerSettings)))


def _all_problem_keywords() -> tuple[str, ...]:
    out: list[str] = []
    for name in PROBLEMS:
        out += [k for k in problem_keywords(name) if k not in out]
    return tuple(out)


@dataclass(frozen=True)
class Exercise:
    """One exercise axis value: a problem's built-in exercise or an exercise file.

    Attributes:
        name: its name in the table ("K1", or the file's stem after the problem).
        problem: "K1" or "L5".
        file: absolute path of the exercise file, or None for the built-in exercise.
        knee_sign: "auto", "1" or "-1" (OpenSim files only).
        sha256: the file's content hash ("" for a built-in exercise).
    """

    name: str
    problem: str
    file: str | None = None
    knee_sign: str = "auto"
    sha256: str = ""

    def identity(self) -> dict[str, Any]:
        """JSON-ready inputs that define it (a file by its name and content)."""
        out: dict[str, Any] = {"problem": self.problem}
        if self.file:
            out.update(file=Path(self.file).name, sha256=self.sha256, knee_sign=self.knee_sign)
        return out


@dataclass(frozen=True)
class SubjectSpec:
    """One subject axis value: a subject file or a generated subject (SI units).

    Attributes:
        name: the subject's name.
        sex: "male" or "female".
        mass: kg; height: m.
        file: absolute path of the subject file, or None when generated.
        fes_fraction: the stimulated share of T_max for every group (generated), or None.
        sha256: the file's content hash ("" when generated).
    """

    name: str
    sex: str
    mass: float
    height: float
    file: str | None = None
    fes_fraction: float | None = None
    sha256: str = ""

    def identity(self) -> dict[str, Any]:
        """JSON-ready inputs that define it (a file by its name and content)."""
        if self.file:
            return {"file": Path(self.file).name, "sha256": self.sha256}
        return {"name": self.name, "sex": self.sex, "body_mass_kg": self.mass,
                "height_m": self.height, "fes_fraction": self.fes_fraction}


@dataclass(frozen=True)
class Cell:
    """One cell of a study: an action on one subject, exercise, settings and seed.

    Attributes:
        index: its place in the study's order (0-based).
        action: "check", "optimize" or "simulate".
        subject, exercise: the axis values.
        settings: keyword -> value, only those the action takes, in the file's order.
        seed: the sensor-noise seed (simulate), else None.
        key: 16 hex digits of the sha256 of its canonical inputs (:func:`cell_key`).
    """

    index: int
    action: str
    subject: SubjectSpec
    exercise: Exercise
    settings: Mapping[str, Any]
    seed: int | None
    key: str

    def inputs(self) -> dict[str, Any]:
        """The canonical inputs that are hashed (JSON-ready)."""
        return {"action": self.action, "subject": self.subject.identity(),
                "exercise": self.exercise.identity(), "settings": dict(self.settings),
                "seed": self.seed}


@dataclass(frozen=True)
class Outputs:
    """What a study writes besides each cell's row (see the module docstring)."""

    table: str = "csv"
    cell_files: bool = True
    cell_plots: bool = False
    summary_plot: bool = True
    plot_x: str = "body_mass_kg"
    plot_y: str | None = None


@dataclass(frozen=True)
class Study:
    """A loaded, validated study.

    Attributes:
        name: the study's name.
        source: the study file (absolute), or "" for a study built in Python.
        run: the actions, in order.
        subjects, exercises: the axis values, in order.
        settings: keyword -> its values (the settings axes), in the file's order.
        seeds: simulate's seeds.
        outputs: what to write.
        cells: the expanded cells, in the study's order, each once.
        text: the study file's text ("" when built in Python).
    """

    name: str
    source: str
    run: tuple[str, ...]
    subjects: tuple[SubjectSpec, ...]
    exercises: tuple[Exercise, ...]
    settings: Mapping[str, tuple[Any, ...]]
    seeds: tuple[int, ...]
    outputs: Outputs
    cells: tuple[Cell, ...] = field(default=())
    text: str = ""

    @property
    def setting_names(self) -> tuple[str, ...]:
        return tuple(self.settings)


def cell_key(inputs: Mapping[str, Any]) -> str:
    """16 hex digits of sha256(canonical JSON of ``inputs`` and :data:`CELL_FORMAT`):
    keys sorted, no spaces, floats as Python writes them (shortest round-trip)."""
    text = json.dumps({"format": CELL_FORMAT, **inputs}, sort_keys=True,
                      separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


# ------------------------------------------------------------------------------ loading


def load_study(path: str | os.PathLike[str]) -> Study:
    """Read, validate and expand a study file (layout in the module docstring).

    Raises:
        StudyError: one line naming the file, the key, the value and what is allowed.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
        data = tomllib.loads(text)
    except FileNotFoundError:
        raise StudyError(f"study file {path} does not exist") from None
    except OSError as exc:
        raise StudyError(f"cannot read study file {path}: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise StudyError(f"study file {path} is not UTF-8 text: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise StudyError(f"study file {path} is not valid TOML: {exc}") from None
    return study_from_mapping(data, source=str(path.resolve()), default_name=path.stem,
                              base=path.resolve().parent, text=text)


def study_from_mapping(data: Mapping[str, Any], *, source: str = "",
                       default_name: str = "study", base: Path | None = None,
                       text: str = "") -> Study:
    """A study from the parsed contents of a study file (relative paths from ``base``,
    default the working directory); errors name ``source``."""
    where = f" (study file {source})" if source else ""
    base = base or Path.cwd()

    def fail(msg: str) -> StudyError:
        return StudyError(msg + where)

    if not isinstance(data, Mapping):
        raise fail(f"a study must be a table, got {data!r}")
    for section in data:
        if section not in STUDY_SECTIONS:
            raise fail(f"unknown section [{section}]; allowed: "
                       f"{', '.join(f'[{s}]' for s in STUDY_SECTIONS)}")
    for section in ("subjects", "exercises"):
        if section not in data:
            raise fail(f"missing the [{section}] table (an axis of the study)")
    head = checked_table(data.get("study", {}), "study", STUDY_KEYS, fail)
    name = head.get("name", default_name)
    if not isinstance(name, str) or not name.strip():
        raise fail(f"study.name must be a non-empty string, got {name!r}")
    run = _string_list(head.get("run", ["check"]), "study.run", ACTIONS, fail)
    if len(set(run)) != len(run):
        raise fail(f"study.run lists an action twice: {list(run)}; allowed: {list(ACTIONS)}")
    seeds_raw = head.get("seeds", [0])
    seeds_raw = seeds_raw if isinstance(seeds_raw, list) else [seeds_raw]
    if not seeds_raw:
        raise fail("study.seeds is an empty axis; give at least one seed (an integer >= 0)")
    for s in seeds_raw:
        if not (isinstance(s, int) and not isinstance(s, bool) and s >= 0):
            raise fail(f"study.seeds must be integers >= 0, got {s!r}")
    seeds = tuple(dict.fromkeys(seeds_raw))

    subjects = _subjects(checked_table(data["subjects"], "subjects", fail=fail), base, fail)
    exercises = _exercises(checked_table(data["exercises"], "exercises", fail=fail), base, fail)
    settings = _settings(checked_table(data.get("settings", {}), "settings", fail=fail), run,
                         exercises, fail)
    outputs = _outputs(checked_table(data.get("outputs", {}), "outputs", fail=fail), run, fail)
    study = Study(name=name.strip(), source=source, run=run, subjects=subjects,
                  exercises=exercises, settings=settings, seeds=seeds, outputs=outputs,
                  text=text)
    return Study(**{**{f.name: getattr(study, f.name) for f in fields(Study)},
                    "cells": expand(study)})


def _unique(names: Sequence[str], axis: str, fail) -> None:
    """Each entry of an axis needs its own name (its cells' labels)."""
    dup = sorted({n for n in names if list(names).count(n) > 1})
    if dup:
        raise fail(f"{axis}: the name(s) {dup} appear twice; each needs its own name")


def _string_list(value: object, name: str, allowed: Sequence[str], fail) -> tuple[str, ...]:
    items = value if isinstance(value, list) else [value]
    if not items:
        raise fail(f"{name} is an empty axis; give at least one of {list(allowed)}")
    for v in items:
        if v not in allowed:
            raise fail(f"{name} must be one of {list(allowed)}, got {v!r}")
    return tuple(items)


def _file(value: object, name: str, base: Path, fail) -> Path:
    if not isinstance(value, str) or not value:
        raise fail(f"{name} must be a file path (a string), got {value!r}")
    path = Path(value).expanduser()
    path = path if path.is_absolute() else base / path
    if not path.is_file():
        raise fail(f"{name} = {value!r}: no such file ({path})")
    return path.resolve()


def _subjects(table: Mapping[str, Any], base: Path, fail) -> tuple[SubjectSpec, ...]:
    from emsmpc.io.subject_files import load_subject

    checked_table(table, "subjects", SUBJECT_KEYS, fail)
    out: list[SubjectSpec] = []
    files = table.get("files", [])
    if not isinstance(files, list):
        raise fail(f"subjects.files must be a list of subject file paths, got {files!r}")
    for i, value in enumerate(files):
        path = _file(value, f"subjects.files[{i}]", base, fail)
        try:
            subject = load_subject(path)
        except EmsmpcError as exc:
            raise fail(f"subjects.files[{i}]: {exc}") from None
        out.append(SubjectSpec(name=subject.name, sex=subject.sex, mass=subject.mass,
                               height=subject.height, file=str(path), sha256=_sha256(path)))
    if "generated" in table:
        try:
            people = generate_population(table["generated"], field="subjects.generated")
        except ConfigError as exc:
            raise fail(str(exc)) from None
        out += [_generated_spec(p) for p in people]
    if not out:
        raise fail("subjects is an empty axis: give subjects.files and/or "
                   "[subjects.generated]")
    _unique([s.name for s in out], "subjects (subject.name in a file)", fail)
    return tuple(out)


def _generated_spec(p: GeneratedSubject) -> SubjectSpec:
    return SubjectSpec(name=p.name, sex=p.sex, mass=p.mass, height=p.height,
                       fes_fraction=p.fes_fraction)


def _exercises(table: Mapping[str, Any], base: Path, fail) -> tuple[Exercise, ...]:
    from emsmpc.io.opensim import OPENSIM_SUFFIXES, load_reference

    checked_table(table, "exercises", EXERCISE_KEYS, fail)
    out: list[Exercise] = []
    problems = table.get("problems", [])
    if problems:
        for p in _string_list(problems, "exercises.problems", tuple(PROBLEMS), fail):
            out.append(Exercise(name=p, problem=p))
    files = table.get("files", [])
    if not isinstance(files, list):
        raise fail("exercises.files must be a list of tables {problem = ..., file = ...}, "
                   f"got {files!r}")
    for i, spec in enumerate(files):
        name = f"exercises.files[{i}]"
        spec = checked_table(spec, name, EXERCISE_FILE_KEYS, fail)
        for key in ("problem", "file"):
            if key not in spec:
                raise fail(f"{name}.{key} is missing (required)")
        problem = spec["problem"]
        if problem not in PROBLEMS:
            raise fail(f"{name}.problem must be one of {sorted(PROBLEMS)}, got {problem!r}")
        path = _file(spec["file"], f"{name}.file", base, fail)
        sign = str(spec.get("knee_sign", "auto"))
        if sign not in KNEE_SIGNS:
            raise fail(f"{name}.knee_sign must be one of {list(KNEE_SIGNS)}, got "
                       f"{spec.get('knee_sign')!r}")
        opensim = path.suffix.lower() in OPENSIM_SUFFIXES
        if sign != "auto" and not opensim:
            raise fail(f"{name}.knee_sign is for OpenSim .mot/.sto files; {path.name} is CSV")
        joints = free_joints(problem)
        try:
            kw = {} if sign == "auto" or "knee_flexion" not in joints else {
                "knee_sign": int(sign)}
            load_reference(path, joints, **kw)
        except ConfigError as exc:
            raise fail(f"{name}.file {path.name} for {problem} (free joints "
                       f"{list(joints)}): {exc}") from None
        label = spec.get("name", f"{problem}:{path.stem}")
        if not isinstance(label, str) or not label:
            raise fail(f"{name}.name must be a non-empty string, got {label!r}")
        out.append(Exercise(name=label, problem=problem, file=str(path), knee_sign=sign,
                            sha256=_sha256(path)))
    if not out:
        raise fail("exercises is an empty axis: give exercises.problems (e.g. ['K1', 'L5']) "
                   "and/or exercises.files")
    _unique([e.name for e in out], "exercises", fail)
    return tuple(out)


_FREE_JOINTS: dict[str, tuple[str, ...]] = {}


def free_joints(problem: str) -> tuple[str, ...]:
    """The free joints of a reference problem (its default model's), cached."""
    if problem not in _FREE_JOINTS:
        _FREE_JOINTS[problem] = tuple(PROBLEMS[problem]().model.free_joints)
    return _FREE_JOINTS[problem]


def _settings(table: Mapping[str, Any], run: tuple[str, ...], exercises: tuple[Exercise, ...],
              fail) -> dict[str, tuple[Any, ...]]:
    problem_kw = _all_problem_keywords()
    action_kw = [k for a in ACTIONS for k in ACTION_KEYWORDS[a]]
    allowed = list(dict.fromkeys([*problem_kw, *action_kw]))
    out: dict[str, tuple[Any, ...]] = {}
    for key, raw in table.items():
        if key not in allowed:
            raise fail(f"settings.{key} is not a known keyword; allowed: {', '.join(allowed)}")
        values = raw if isinstance(raw, list) else [raw]
        if key == "moves_deg" and values and not isinstance(values[0], list):
            values = [raw]
        if not values:
            raise fail(f"settings.{key} is an empty axis; give at least one value")
        if key not in problem_kw:
            actions = [a for a in ACTIONS if key in ACTION_KEYWORDS[a]]
            if not set(actions) & set(run):
                raise fail(f"settings.{key} is a keyword of {' and '.join(actions)}, which "
                           f"this study does not run (study.run = {list(run)})")
            for v in values:
                _check_action_value(key, v, fail)
        else:
            takers = [e.problem for e in exercises if key in problem_keywords(e.problem)]
            if not takers:
                owners = [p for p in PROBLEMS if key in problem_keywords(p)]
                raise fail(f"settings.{key} is a keyword of {owners}, and this study's "
                           f"exercises are of {sorted({e.problem for e in exercises})}")
            for v in values:
                for problem in dict.fromkeys(takers):
                    _check_problem_value(problem, key, v, fail)
        dedup: list[Any] = []
        for v in values:
            if v not in dedup:
                dedup.append(v)
        out[key] = tuple(dedup)
    return out


def _check_action_value(key: str, v: object, fail) -> None:
    if key in CHOICES:
        if v not in CHOICES[key]:
            raise fail(f"settings.{key} must be one of {list(CHOICES[key])}, got {v!r}")
    elif key in _BOOLEAN_KEYWORDS:
        if not isinstance(v, bool):
            raise fail(f"settings.{key} must be true or false, got {v!r}")
    elif key == "qp":
        allowed = qp_solvers()
        if v not in allowed:
            raise fail(f"settings.qp must be one of {allowed}, got {v!r}")
    else:
        unit, low, high, low_open = _NUMBER_KEYWORDS[key]
        try:
            number(v, f"settings.{key}", unit, low=low, high=high, low_open=low_open)
        except ConfigError as exc:
            raise fail(str(exc)) from None


def qp_solvers() -> list[str]:
    """The QP solvers RTI can use here (daqp, osqp, hpipm, the installed qpsolvers
    backends)."""
    return qp_backend_names()


def _check_problem_value(problem: str, key: str, v: object, fail) -> None:
    """Build ``problem`` (default subject, built-in exercise) with key = v: what the
    problem rejects is an error here, with its own message."""
    value = _tuplify(v) if key == "moves_deg" else v
    try:
        PROBLEMS[problem](**{key: value})
    except (EmsmpcError, TypeError, ValueError) as exc:
        raise fail(f"settings.{key} = {v!r} is rejected by {problem}: {exc}") from None


def _tuplify(v: object) -> object:
    return tuple(_tuplify(x) for x in v) if isinstance(v, list) else v


def problem_value(key: str, v: object) -> object:
    """A settings value as the problem factory takes it (lists of moves as tuples)."""
    return _tuplify(v) if key == "moves_deg" else v


def _outputs(table: Mapping[str, Any], run: tuple[str, ...], fail) -> Outputs:
    checked_table(table, "outputs", OUTPUT_KEYS, fail)
    kw: dict[str, Any] = {}
    fmt = table.get("table", "csv")
    if fmt not in TABLE_FORMATS:
        raise fail(f"outputs.table must be one of {list(TABLE_FORMATS)}, got {fmt!r}")
    kw["table"] = fmt
    for key in ("cell_files", "cell_plots", "summary_plot"):
        if key in table:
            if not isinstance(table[key], bool):
                raise fail(f"outputs.{key} must be true or false, got {table[key]!r}")
            kw[key] = table[key]
    from emsmpc.studies.results import plottable_columns

    allowed = plottable_columns()
    for key in ("plot_x", "plot_y"):
        if key in table:
            if table[key] not in allowed:
                raise fail(f"outputs.{key} must be one of {list(allowed)}, got {table[key]!r}")
            kw[key] = table[key]
    return Outputs(**kw)


# ---------------------------------------------------------------------------- expansion


def expand(study: Study) -> tuple[Cell, ...]:
    """The study's cells in its order: per action (study.run), per exercise, per
    settings combination (the product of the settings axes, the file's key order), per
    subject, per seed (simulate only); a keyword enters a cell only if its action takes
    it, and a cell whose inputs repeat an earlier one's is dropped."""
    problem_kw = set(_all_problem_keywords())
    keys = list(study.settings)
    combos = list(itertools.product(*(study.settings[k] for k in keys))) or [()]
    cells: list[Cell] = []
    seen: set[str] = set()
    for action in study.run:
        takes = problem_kw | set(ACTION_KEYWORDS[action])
        seeds: Sequence[int | None] = study.seeds if action == "simulate" else (None,)
        for exercise in study.exercises:
            for combo in combos:
                settings = {k: v for k, v in zip(keys, combo, strict=True) if k in takes}
                for subject in study.subjects:
                    for seed in seeds:
                        proto = Cell(len(cells), action, subject, exercise, settings, seed, "")
                        key = cell_key(proto.inputs())
                        if key in seen:
                            continue
                        seen.add(key)
                        cells.append(Cell(len(cells), action, subject, exercise, settings,
                                          seed, key))
    return tuple(cells)


__all__ = [
    "ACTIONS",
    "ACTION_KEYWORDS",
    "CELL_FORMAT",
    "POPULATION_SEXES",
    "Cell",
    "Exercise",
    "Outputs",
    "Study",
    "StudyError",
    "SubjectSpec",
    "cell_key",
    "expand",
    "free_joints",
    "load_study",
    "problem_keywords",
    "study_from_mapping",
]
