"""Study files shared by the tests of emsmpc.studies (tests/studies)."""

from __future__ import annotations

from pathlib import Path

from emsmpc.studies import Study, load_study

POPULATION = """
[subjects.generated]
seed = 11
[subjects.generated.female]
count = 1
body_mass_kg = [50.0, 60.0]
height_m = [1.55, 1.65]
[subjects.generated.male]
count = 1
body_mass_kg = [90.0, 100.0]
height_m = [1.80, 1.90]
"""
#: The population's woman alone.
ONE_SUBJECT = POPULATION.split("[subjects.generated.male]")[0]

#: 2 subjects x 2 exercises x 2 strengths: at 0.2 of the model's strength neither is in reach
CHECK_2X2X2 = POPULATION + """
[study]
run = ["check"]
[exercises]
problems = ["K1", "L5"]
[settings]
strength_scale = [0.8, 0.2]
[outputs]
summary_plot = false
"""

#: K1 closed loops of 1 s, 4 seeds (deadline far: no run depends on timing)
SIMULATE = ONE_SUBJECT + """
[study]
run = ["simulate"]
seeds = [0, 1, 2, 3]
[exercises]
problems = ["K1"]
[settings]
duration = 1.0
deadline_s = 1.0
[outputs]
summary_plot = false
"""


def study_file(tmp_path: Path, text: str, name: str = "study.toml") -> Study:
    """Write ``text`` as a study file in ``tmp_path`` and load it."""
    path = tmp_path / name
    path.write_text(text)
    return load_study(path)
