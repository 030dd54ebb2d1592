"""Study files: validation (one line naming the file, the key, the value, what is allowed),
expansion into cells, stable cell hashes, generated populations."""

from __future__ import annotations

import numpy as np
import pytest

from emsmpc.models.subject import Subject
from emsmpc.studies import StudyError, cell_key, generate_population, load_study
from emsmpc.studies.description import ACTION_KEYWORDS, expand

BASE = """
[study]
run = ["check"]
[subjects.generated]
seed = 3
[subjects.generated.female]
count = 2
body_mass_kg = [50.0, 70.0]
height_m = [1.55, 1.70]
[exercises]
problems = ["K1"]
"""


def write(tmp_path, text: str, name: str = "s.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


# (file text, words the one-line message must contain: key, value, allowed)
BAD = {
    "unknown section": (BASE + "[plots]\nx = 1\n", ["[plots]", "allowed", "[settings]"]),
    "unknown study key": (BASE.replace('run = ["check"]', 'run = ["check"]\nworkers = 2'),
                          ["study.workers", "allowed", "seeds"]),
    "unknown action": (BASE.replace('run = ["check"]', 'run = ["chek"]'),
                       ["study.run", "'chek'", "simulate"]),
    "empty run": (BASE.replace('run = ["check"]', "run = []"), ["study.run", "empty axis"]),
    "empty seeds": (BASE.replace('run = ["check"]', 'run = ["simulate"]\nseeds = []'),
                    ["study.seeds", "empty axis"]),
    "empty problems": (BASE.replace('problems = ["K1"]', "problems = []"),
                       ["exercises", "empty axis"]),
    "unknown problem": (BASE.replace('problems = ["K1"]', 'problems = ["K2"]'),
                        ["exercises.problems", "'K2'", "L5"]),
    "empty settings axis": (BASE + "[settings]\nknee_target_deg = []\n",
                            ["settings.knee_target_deg", "empty axis"]),
    "unknown keyword": (BASE + "[settings]\nkne_target_deg = [30.0]\n",
                        ["settings.kne_target_deg", "not a known keyword", "knee_target_deg"]),
    "keyword of an action not run": (BASE + "[settings]\ncontroller = ['rti']\n",
                                     ["settings.controller", "simulate", "study.run"]),
    "value a problem rejects (range of motion)": (
        BASE + "[settings]\nknee_target_deg = [30.0, 200.0]\n",
        ["settings.knee_target_deg", "200.0", "rejected by K1"]),
    "value a problem rejects (horizon)": (BASE + "[settings]\nN = [25, 0]\n",
                                          ["settings.N", "= 0", "integer >= 1"]),
    "bad choice": (BASE.replace('run = ["check"]', 'run = ["simulate"]')
                   + "[settings]\ncontroller = ['mpc']\n",
                   ["settings.controller", "'mpc'", "'rti'", "'nmpc'"]),
    "bad number": (BASE + "[settings]\nstrength_scale = [0.8, -1.0]\n",
                   ["settings.strength_scale", "-1.0", "> 0"]),
    "negative mass": (BASE.replace("[50.0, 70.0]", "[-50.0, 70.0]"),
                      ["subjects.generated.female.body_mass_kg", "-50.0", "(0, 500] kg"]),
    "min above max": (BASE.replace("[1.55, 1.70]", "[1.80, 1.70]"),
                      ["subjects.generated.female.height_m", "min <= max", "1.8"]),
    "no count": (BASE.replace("count = 2\n", ""),
                 ["subjects.generated.female.count", "missing"]),
    "unknown sex": (BASE.replace("[subjects.generated.female]", "[subjects.generated.other]"),
                    ["subjects.generated.other", "allowed", "female"]),
    "no subjects": ("[exercises]\nproblems = ['K1']\n", ["[subjects]", "missing"]),
    "empty subjects": ("[subjects]\nfiles = []\n[exercises]\nproblems = ['K1']\n",
                       ["subjects", "empty axis"]),
    "subject file not there": (BASE.replace("[subjects.generated]",
                                            '[subjects]\nfiles = ["nope.toml"]\n'
                                            '[subjects.generated]'),
                               ["subjects.files[0]", "'nope.toml'", "no such file"]),
    "bad output": (BASE + "[outputs]\ntable = 'xlsx'\n", ["outputs.table", "'xlsx'", "csv"]),
    "not TOML": ("[study\nrun=", ["not valid TOML"]),
    "an exercise twice": (BASE.replace('problems = ["K1"]', 'problems = ["K1", "K1"]'),
                          ["exercises", "['K1'] appear twice"]),
    "a study key not a table": ('study = 3\n' + BASE.split("[study]")[1].split("\n", 2)[2],
                                ["study must be a table", "3"]),
}


@pytest.mark.parametrize("case", list(BAD))
def test_a_bad_study_file_is_one_line_naming_file_key_value(tmp_path, case):
    text, words = BAD[case]
    path = write(tmp_path, text)
    with pytest.raises(StudyError) as err:
        load_study(path)
    msg = str(err.value)
    assert "\n" not in msg, msg
    assert str(path.name) in msg, msg
    for w in words:
        assert w in msg, (w, msg)


def test_a_subject_file_error_names_the_study_key_and_the_subject_file(tmp_path):
    bad = write(tmp_path, '[subject]\nbody_mass_kg = -3.0\nheight_m = 1.7\nsex = "male"\n',
                "bad_subject.toml")
    path = write(tmp_path, BASE.replace("[subjects.generated]",
                                        f'[subjects]\nfiles = ["{bad.name}"]\n'
                                        "[subjects.generated]"))
    with pytest.raises(StudyError, match=r"subjects.files\[0\].*body_mass_kg.*-3.0.*"
                       r"bad_subject.toml.*s.toml"):
        load_study(path)


def test_cells_cross_the_axes_in_order_and_only_take_their_keywords(tmp_path):
    text = BASE.replace('run = ["check"]', 'run = ["check", "simulate"]\nseeds = [0, 1]') + (
        "[settings]\nknee_target_deg = [30.0, 40.0]\ncontroller = ['rti']\n"
        "strength_scale = [0.8, 1.0]\n")
    study = load_study(write(tmp_path, text))
    check = [c for c in study.cells if c.action == "check"]
    sim = [c for c in study.cells if c.action == "simulate"]
    # check: 2 targets x 2 strengths x 2 subjects; the controller is not its keyword
    assert len(check) == 8 and all("controller" not in c.settings for c in check)
    # simulate: strength_scale is not its keyword: 2 targets x 2 subjects x 2 seeds
    assert len(sim) == 8 and all(set(c.settings) == {"knee_target_deg", "controller"}
                                 for c in sim)
    assert [c.index for c in study.cells] == list(range(16))
    assert len({c.key for c in study.cells}) == 16
    assert {c.seed for c in check} == {None} and {c.seed for c in sim} == {0, 1}
    assert check[0].settings == {"knee_target_deg": 30.0, "strength_scale": 0.8}
    assert [c.subject.name for c in check[:2]] == ["f01", "f02"]
    assert set(ACTION_KEYWORDS) == {"check", "optimize", "simulate"}


def test_cell_keys_are_stable_and_follow_the_inputs(tmp_path):
    a = load_study(write(tmp_path, BASE, "a.toml"))
    b = load_study(write(tmp_path, BASE, "b.toml"))
    assert [c.key for c in a.cells] == [c.key for c in b.cells]
    assert expand(a) == a.cells
    inputs = a.cells[0].inputs()
    assert cell_key(inputs) == a.cells[0].key
    assert cell_key({**inputs, "seed": 1}) != a.cells[0].key
    # an exercise file enters by its content: editing it changes the key
    csv = tmp_path / "knee.csv"
    csv.write_text("time_s,knee_flexion_deg\n0,90\n1,60\n2,90\n")
    text = BASE.replace('problems = ["K1"]',
                        'files = [{ problem = "K1", file = "knee.csv" }]')
    k1 = load_study(write(tmp_path, text, "c.toml")).cells[0].key
    csv.write_text("time_s,knee_flexion_deg\n0,90\n1,50\n2,90\n")
    k2 = load_study(write(tmp_path, text, "c.toml")).cells[0].key
    assert k1 != k2


def test_population_is_reproducible_within_ranges_and_per_sex_streams():
    spec = {"seed": 7, "female": {"count": 50, "body_mass_kg": [45, 90],
                                  "height_m": [1.5, 1.8], "fes_fraction": [0.3, 0.5]}}
    a = generate_population(spec)
    assert a == generate_population(spec)
    mass = np.array([p.mass for p in a])
    height = np.array([p.height for p in a])
    assert mass.min() >= 45 and mass.max() <= 90 and height.min() >= 1.5
    assert height.max() <= 1.8 and mass.std() > 5  # drawn, not constant
    assert [p.name for p in a[:2]] == ["f01", "f02"] and {p.sex for p in a} == {"female"}
    # adding men leaves the women as they were
    both = generate_population({**spec, "male": {"count": 3, "body_mass_kg": [60, 100],
                                                 "height_m": [1.6, 1.9]}})
    assert both[:50] == a and [p.name for p in both[50:]] == ["m01", "m02", "m03"]
    assert generate_population({**spec, "seed": 8})[0] != a[0]
    # the subject model scales the segments from mass and height
    s = a[0].subject()
    assert isinstance(s, Subject) and s.mass == a[0].mass and s.height == a[0].height
    assert s.muscle_parameters()["knee_extensors"].fes_fraction == a[0].fes_fraction
