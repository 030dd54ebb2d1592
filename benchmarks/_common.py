"""Helpers shared by the benchmark scripts (run them as scripts: this folder is on sys.path)."""

from __future__ import annotations

import platform
import shutil
import sys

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


def c_compiler() -> str | None:
    """Path of the C compiler the benchmarks use (gcc, else cc, else clang), or None."""
    return shutil.which("gcc") or shutil.which("cc") or shutil.which("clang")
