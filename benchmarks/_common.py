"""Helpers shared by the benchmark scripts (run them as scripts: this folder is on sys.path)."""

from __future__ import annotations

import argparse
import json
import platform
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

import casadi as ca
import numpy as np


def machine_info() -> dict[str, str]:
    """Platform, processor and the versions that decide the timings."""
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "python": sys.version.split()[0],
        "casadi": ca.__version__,
        "numpy": np.__version__,
    }


#: Where the scripts write their JSON and markdown by default.
RESULTS = Path(__file__).resolve().parent / "results"


def script_parser(doc: str) -> argparse.ArgumentParser:
    """The options every script takes: --quick (a tiny run that only checks the script
    works, writing ``*_quick.*``) and --out (the results folder)."""
    parser = argparse.ArgumentParser(description=doc.strip().splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="tiny run for CI")
    parser.add_argument("--out", type=Path, default=RESULTS, help="results folder")
    return parser


def quantiles_ms(seconds: Sequence[float] | np.ndarray) -> dict[str, float]:
    """min, median, p90, p99, max (ms) and n of the finite samples given in seconds (NaN
    if there are none)."""
    x = np.asarray(seconds, float) * 1e3
    x = x[np.isfinite(x)]
    keys = ("min", "median", "p90", "p99", "max")
    if x.size == 0:
        return {**{k: float("nan") for k in keys}, "n": 0}
    vals = (x.min(), np.median(x), np.percentile(x, 90), np.percentile(x, 99), x.max())
    return {**{k: float(v) for k, v in zip(keys, vals, strict=True)}, "n": int(x.size)}


def write_results(res: dict, out: Path, name: str, quick: bool,
                  markdown: Callable[[dict, Path], None]) -> Path:
    """``<name>.json`` and ``<name>.md`` (``<name>_quick.*`` in quick mode) in ``out``;
    prints the markdown and returns its path."""
    stem = f"{name}_quick" if quick else name
    (out / f"{stem}.json").write_text(json.dumps(res, indent=2))
    md = out / f"{stem}.md"
    markdown(res, md)
    print(md.read_text(), flush=True)
    return md
