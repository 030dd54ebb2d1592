"""The summary plot of a study's results table: one figure against another, per series.

    from emsmpc.io.study_plots import plot_summary
    plot_summary(rows, "summary.png", x="body_mass_kg", y="margin_min")

``rows`` are the study's rows (dicts with the columns of :mod:`emsmpc.studies.results`:
``action``, ``exercise``, ``status``, ``setting.<keyword>`` and the figures); matplotlib
is imported when a plot is made (the ``plots`` extra).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any


def _text(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, tuple)):
        return repr(list(v))
    return "" if v is None else (f"{v:g}" if isinstance(v, float) else str(v))


def plot_summary(rows: Sequence[Mapping[str, Any]], path: str | Path, *, x: str = "body_mass_kg",
                 y: str | None = None, title: str = "") -> Path:
    """Write a PNG: ``y`` against ``x``, one series per action, exercise and value of
    each settings axis that varies (markers
    filled for "ok", open for "failed"; "error" cells are counted in the legend, not
    drawn); for a margin, the line 0 (reachable above it).

    Needs matplotlib (``pip install "emsmpc[plots]"``); ModuleNotFoundError otherwise.
    Uses matplotlib's object API with the Agg canvas (no global state, any thread).
    """
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ModuleNotFoundError as exc:
        raise ModuleNotFoundError(f"the summary plot needs matplotlib (pip install "
                                  f"'emsmpc[plots]'): {exc}") from None
    if y is None:
        y = "margin_min" if any(r.get("action") == "check" for r in rows) else "rmse_deg_max"
    fig = Figure(figsize=(7.5, 4.5), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    # one series per action, exercise and value of each settings axis that varies
    varying = [k for k in (rows[0] if rows else {}) if k.startswith("setting.")
               and len({_text(r.get(k)) for r in rows}) > 1]
    series: dict[str, list[Mapping[str, Any]]] = {}
    for r in rows:
        label = " ".join([f"{r.get('action')} {r.get('exercise')}",
                          *(f"{k.removeprefix('setting.')}={_text(r.get(k))}"
                            for k in varying if r.get(k) is not None)])
        series.setdefault(label, []).append(r)
    markers = "osD^v<>ph"
    for i, (label, rs) in enumerate(series.items()):
        pts = [(r.get(x), r.get(y), r.get("status")) for r in rs]
        good = [(a, b, s) for a, b, s in pts if isinstance(a, (int, float))
                and isinstance(b, (int, float)) and math.isfinite(b)]
        errors = sum(1 for r in rs if r.get("status") == "error")
        text = label + (f" ({errors} error{'s' if errors > 1 else ''})" if errors else "")
        color = f"C{i % 10}"
        ok = [(a, b) for a, b, s in good if s == "ok"]
        bad = [(a, b) for a, b, s in good if s != "ok"]
        m = markers[i % len(markers)]
        ax.scatter([a for a, _ in ok], [b for _, b in ok], marker=m, color=color, label=text)
        if bad:
            ax.scatter([a for a, _ in bad], [b for _, b in bad], marker=m,
                       facecolors="none", edgecolors=color,
                       label=f"{label}: failed ({len(bad)})")
        elif not ok:
            ax.scatter([], [], marker=m, color=color, label=text)
    if y.startswith("margin"):
        ax.axhline(0.0, color="0.3", lw=0.8, ls="--")
        ax.annotate("reachable above", xy=(0.01, 0.0), xycoords=("axes fraction", "data"),
                    xytext=(2, 3), textcoords="offset points", fontsize=8, color="0.3")
    units = {"body_mass_kg": "body mass (kg)", "height_m": "height (m)",
             "margin_min": "worst reachability margin (1 - need / capacity)",
             "rmse_deg_max": "worst joint RMSE (deg)", "charge_uC": "total charge (uC)"}
    ax.set_xlabel(units.get(x, x))
    ax.set_ylabel(units.get(y, y))
    ax.set_title(title, fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path
