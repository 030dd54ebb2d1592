"""Studies at scale: many subjects, exercises and settings, one results table.

    from emsmpc.studies import load_study, run_study
    study = load_study("examples/studies/reachability.toml")    # validated, expanded
    run = run_study(study, "emsmpc-out/study", engine="dask", workers=2)
    run.counts, run.table, run.plot

- :mod:`~emsmpc.studies.description`: the study file (TOML), its validation, the cells
  and their hashes;
- :mod:`~emsmpc.studies.population`: generated subjects (mass and height by sex, seeded);
- :mod:`~emsmpc.studies.cells`: one cell (check, optimize, simulate) and the per-process
  cache of what it builds;
- :mod:`~emsmpc.studies.engine`: sequential and Dask execution, resume, progress;
- :mod:`~emsmpc.studies.results`: the table (CSV or Parquet) and the summary plot.

Dask (``dask`` and ``distributed``) is the optional extra ``study``; the sequential
engine needs neither.
"""

from emsmpc.studies.cells import cache_stats, clear_cache, run_cell
from emsmpc.studies.description import (
    ACTIONS,
    Cell,
    Study,
    StudyError,
    cell_key,
    load_study,
    study_from_mapping,
)
from emsmpc.studies.engine import StudyRun, collect_rows, pending_cells, run_study
from emsmpc.studies.population import GeneratedSubject, generate_population
from emsmpc.studies.results import TIMING_COLUMNS, read_csv_table, without_timings

__all__ = [
    "ACTIONS",
    "TIMING_COLUMNS",
    "Cell",
    "GeneratedSubject",
    "Study",
    "StudyError",
    "StudyRun",
    "cache_stats",
    "cell_key",
    "clear_cache",
    "collect_rows",
    "generate_population",
    "load_study",
    "pending_cells",
    "read_csv_table",
    "run_cell",
    "run_study",
    "study_from_mapping",
    "without_timings",
]
