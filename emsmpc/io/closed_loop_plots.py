"""Plots of a closed-loop :class:`~emsmpc.sim.closed_loop.ClosedLoopTrace` (PNG files).

    paths = plot_trace(trace, "out/")   # angles, stimulation, activations, solve_times
    fig = stimulation_figure(trace)     # the same figure, unsaved (for tests)

Needs matplotlib (``pip install "emsmpc[plots]"``); the Agg canvas, no pyplot state.
Every figure has a two-line title (what is shown; the run), axis labels with units and
its legends in a column right of the panels.

- ``angles.png``: per free joint, the plant's true q, q_ref and the controller's
  measured q (dots) in deg vs time, the range of motion shaded outside [q_min, q_max];
  below it the tracking error q - q_ref (deg, plant, true) on a scale of at most
  +-5 deg, an error beyond the scale marked at its edge with its peak stated.
- ``stimulation.png``: the stimulation the plant received (after its delay, if any) per
  muscle group, u 0..1 on the left axis and the stimulator's mA at the fixed pulse width
  (or us at the fixed current) on the right; a strip below the panels shows the samples
  where the controller fell back (shifted plan / ramp-down / stopped), counted per
  reason, and the same samples are shaded faintly behind the stimulation. Each group's
  recruitment threshold u_thr is a dotted line in its colour; the legend states each
  group's threshold switches per second of the commands, a panel title the
  co-contraction index of the joint's agonist/antagonist pair (see
  :mod:`emsmpc.sim.comfort`).
- ``activations.png``: the plant's true activations per group, same panels and colours.
- ``solve_times.png``: histogram of the controller's solve time per sample (ms) with the
  deadline; RTI's preparation/feedback split when the controller reports one; the solve
  time against simulated time. Log axes (when the times span more than a factor 20) are
  labelled with plain numbers (0.5, 1, 2, 5, 20). The axes end at 3 x the deadline:
  samples above are drawn at the edge and counted ("N samples above X ms, max Y ms").
"""

from __future__ import annotations

import math
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from emsmpc.io.solution_plots import (
    _MEASURED,
    _REF,
    _TRUE,
    _device_value,
    _error_panel,
    _finish,
    _group_panels,
    _groups_by_joint,
    _layout,
    _legend,
    _matplotlib,
    _plural,
    _rom_bands,
    _rom_handle,
    _save,
    _scale_note,
    _u_top,
    group_colour,
    joint_label,
    wrap_title,
)
from emsmpc.sim.closed_loop import ClosedLoopTrace

PLOT_NAMES: tuple[str, ...] = ("angles.png", "stimulation.png", "activations.png",
                               "solve_times.png")
_DEADLINE = "tab:red"
#: The solve-time axes end at this multiple of the deadline.
CLIP_DEADLINES = 3.0
#: How each non-"ok" status is drawn in the fallback strip: (label, colour).
FALLBACK_KINDS: dict[str, tuple[str, str]] = {
    "fallback_shifted": ("shifted plan", "#f4a261"),
    "fallback_ramp": ("ramp-down to zero", "#d62728"),
    "stopped": ("groups stopped at the range of motion", "#6a3d9a"),
    "other": ("other", "0.3"),
}


def _mpl() -> tuple[Any, Any, Any]:
    try:
        return _matplotlib()
    except ModuleNotFoundError as exc:
        raise ModuleNotFoundError(str(exc).replace("plot_solution", "plot_trace")) from None


def _title(trace: ClosedLoopTrace, what: str) -> str:
    m = trace.metrics
    if len(trace.joint_names) == 1:
        rmse = f"RMSE {m['rmse_deg'][trace.joint_names[0]]:.2f} deg"
    else:
        rmse = f"RMSE {m['rmse_deg_overall']:.2f} deg overall"
    n_fb = sum(m["fallbacks"].values())
    sensed = " through IMUs (IMU inverse kinematics)" if trace.sensing == "imu" else ""
    return (f"{what}\n{trace.problem} closed loop, controller {trace.controller}, noise "
            f"{trace.noise}{sensed}, seed {trace.seed}: {rmse}, {n_fb} "
            f"fallback{'s' if n_fb != 1 else ''}")


def _sample_dt(trace: ClosedLoopTrace) -> float:
    """s, the controller's sample time."""
    if trace.t_s.size > 1:
        return float(trace.t_s[1] - trace.t_s[0])
    return float(trace.t[-1] - trace.t_s[0]) if trace.t.size > 1 else 1.0


# ---------------------------------------------------------------- angles


def angles_figure(trace: ClosedLoopTrace) -> Any:
    """Figure of ``angles.png``: per free joint, true q, q_ref and measured q (deg) with
    the range of motion shaded, and the tracking error q - q_ref (deg) below."""
    _mpl()
    _, _, Patch = _matplotlib()
    tr = trace
    nq = len(tr.joint_names)
    fig, axes, cells = _layout([2.0, 1.25] * nq)
    m = tr.metrics
    for j, name in enumerate(tr.joint_names):
        ax, ax_err = axes[2 * j], axes[2 * j + 1]
        q, ref = np.degrees(tr.q[:, j]), np.degrees(tr.q_ref[:, j])
        meas = np.degrees(tr.q_meas[:, j])
        lo, hi = math.degrees(float(tr.q_min[j])), math.degrees(float(tr.q_max[j]))
        _rom_bands(ax, lo, hi, np.concatenate([q, ref]))
        (h_ref,) = ax.plot(tr.t, ref, color=_REF, lw=1.0, ls="--", zorder=4)
        (h_meas,) = ax.plot(tr.t_s, meas, **_MEASURED)
        (h_q,) = ax.plot(tr.t, q, color=_TRUE, lw=1.6, zorder=3.5)
        ax.set_ylabel("angle (deg)")
        ax.set_title(
            f"{joint_label(name)}: RMSE {m['rmse_deg'][name]:.2f} deg, peak error "
            f"{m['peak_error_deg'][name]:.2f} deg, range of motion [{lo:.0f}, {hi:.0f}] deg",
            fontsize=9, loc="left",
        )
        if j == 0:
            _legend(cells[0], [
                (h_q, "q (plant, true)"),
                (h_ref, "q_ref (reference)"),
                (h_meas, "q measured by the controller\n"
                         + ("(IMUs + IMU inverse kinematics, " if tr.sensing == "imu"
                            else f"({tr.noise} noise, ")
                         + f"{1e3 * _sample_dt(tr):.0f} ms samples)"),
                _rom_handle(Patch),
            ])
        ref_s = np.interp(tr.t_s, tr.t, ref)
        entries = _error_panel(ax_err, tr.t, q - ref, name, "q - q_ref (plant, true)",
                               measured=(tr.t_s, meas - ref_s, "measured q - q_ref"))
        _legend(cells[2 * j + 1], entries)
    what = "Joint angles (deg) and tracking error q - q_ref (deg) per free joint"
    return _finish(fig, axes, tr.t, _title(tr, what))


# ---------------------------------------------------------------- stimulation


def fallback_kind(status: str, reason: str | None) -> str | None:
    """The strip's kind of a sample (a key of :data:`FALLBACK_KINDS`), None for a fresh
    solution."""
    if status == "ok" and not reason:
        return None
    return status if status in FALLBACK_KINDS else "other"


def fallback_runs(trace: ClosedLoopTrace) -> list[tuple[float, float, str]]:
    """(start s, end s, kind) of each run of consecutive samples of one fallback kind;
    sample k covers [t_s[k], t_s[k] + dt)."""
    dt = _sample_dt(trace)
    kinds = [fallback_kind(s, f) for s, f in zip(trace.status, trace.fallback, strict=True)]
    runs: list[tuple[float, float, str]] = []
    for k, kind in enumerate(kinds):
        if kind is None:
            continue
        t0 = float(trace.t_s[k])
        if runs and runs[-1][2] == kind and math.isclose(runs[-1][1], t0, abs_tol=1e-9):
            runs[-1] = (runs[-1][0], t0 + dt, kind)
        else:
            runs.append((t0, t0 + dt, kind))
    return runs


def _reason_text(reasons: Counter[str]) -> str:
    return ", ".join(f"{r.replace('_', ' ')} {n}" for r, n in reasons.most_common())


def _fallback_strip(ax: Any, cell: Any, trace: ClosedLoopTrace, panels: list[Any]) -> bool:
    """The strip row: one span per fallback run, coloured by kind, with counts per kind
    and reason in the legend; the same runs shaded faintly behind ``panels``. Returns
    whether there was any fallback."""
    _, _, Patch = _matplotlib()
    runs = fallback_runs(trace)
    per_kind: dict[str, Counter[str]] = {}
    for s, f in zip(trace.status, trace.fallback, strict=True):
        kind = fallback_kind(s, f)
        if kind is not None:
            per_kind.setdefault(kind, Counter())[f or "no reason given"] += 1
    t_end = float(trace.t[-1]) if trace.t.size > 1 else float(trace.t_s[-1]) + 1.0
    narrow = 0.004 * max(t_end - float(trace.t_s[0]), 1e-9)
    for t0, t1, kind in runs:
        colour = FALLBACK_KINDS[kind][1]
        ax.axvspan(t0, t1, color=colour, alpha=0.9, lw=0)
        if t1 - t0 < narrow:  # keep a lone sample of a long run visible: a 2 pt bar
            ax.axvline(0.5 * (t0 + t1), color=colour, lw=2.0)
        for p in panels:
            p.axvspan(t0, t1, color=colour, alpha=0.10, lw=0, zorder=0)
    ax.set_ylim(0.0, 1.0)
    ax.set_yticks([])
    ax.set_ylabel("fallback", rotation=0, ha="right", va="center", fontsize=8)
    dt_ms = 1e3 * _sample_dt(trace)
    ax.set_title(f"controller fallbacks per {dt_ms:.0f} ms sample (not stimulation)",
                 fontsize=9, loc="left")
    if not runs:
        ax.text(0.5, 0.5, f"none: every one of the {len(trace.status)} samples applied a "
                "fresh solution", transform=ax.transAxes, ha="center", va="center",
                fontsize=8, color="0.35")
        return False
    entries = []
    for kind, reasons in sorted(per_kind.items(), key=lambda kv: -sum(kv[1].values())):
        label, colour = FALLBACK_KINDS[kind]
        n = sum(reasons.values())
        entries.append((Patch(color=colour, lw=0),
                        f"{label}: {_plural(n, 'sample')}\n({_reason_text(reasons)})"))
    _legend(cell, entries, title="fallback (shifted plan / ramp-down)")
    return True


def _comfort_marks(trace: ClosedLoopTrace, axes: list[Any], cells: list[Any], top: float
                   ) -> float:
    """Into the group panels: each group's threshold as a dotted line, its threshold
    switches per second in its legend entry, the pair's co-contraction index in the
    panel title. Returns the u-axis top (raised if a threshold lies above it)."""
    from matplotlib.lines import Line2D

    m = trace.metrics
    thr = trace.threshold_array()
    known = thr[np.isfinite(thr)]
    if known.size:
        new_top = _u_top([trace.u_applied, 1.05 * known])
        if new_top > top:
            top = new_top
            for ax in axes[: len(_groups_by_joint(trace))]:
                ax.set_ylim(0.0, top)
    switches = m.get("switches_per_s", {})
    cci = m.get("co_contraction", {})
    for ax, cell, (label, idx) in zip(axes, cells, _groups_by_joint(trace), strict=False):
        drawn = False
        for i in idx:
            if math.isfinite(thr[i]):
                ax.axhline(thr[i], color=group_colour(trace.group_names[i]), lw=1.0, ls=":",
                           zorder=2.5)
                drawn = True
        if label in cci:
            ax.set_title(f"{ax.get_title(loc='left')}; co-contraction index "
                         f"{cci[label]:.3f} (0 none, 1 identical activations)",
                         fontsize=9, loc="left")
        legend = cell.get_legend()
        if legend is None:
            continue
        entries = []
        for i, h, text in zip(idx, legend.legend_handles, [t.get_text() for t in legend.texts],
                              strict=True):
            rate = switches.get(trace.group_names[i], float("nan"))
            rate_text = f"{rate:.2f}" if math.isfinite(rate) else "n/a"
            entries.append((h, f"{text}\n{rate_text} threshold switches/s"))
        if drawn:
            shown = sorted({float(thr[i]) for i in idx if math.isfinite(thr[i])})
            values = ", ".join(f"{v:.3f}{_device_value(v, trace.device)}" for v in shown)
            entries.append((Line2D([], [], color="0.3", lw=1.0, ls=":"),
                            f"dotted: recruitment threshold u_thr\n{values}"))
        legend.remove()
        _legend(cell, entries)
    return top


def stimulation_figure(trace: ClosedLoopTrace) -> Any:
    """Figure of ``stimulation.png``: applied u (0..1, and the device's mA or us) per
    muscle group as steps with each group's recruitment threshold dotted, its threshold
    switches per second in the legend and each antagonist pair's co-contraction index in
    the panel title; a strip below marks the fallback samples."""
    _mpl()
    tr = trace
    # u_applied[i] was applied over the interval that ends at t[i]
    fig, axes, cells, top = _group_panels(
        tr, tr.u_applied, ylabel="u (0..1)", step="pre", t=tr.t, device=tr.device,
        device_axis=True, extra_rows=(0.55,))
    top = _comfort_marks(tr, axes, cells, top)
    if _fallback_strip(axes[-1], cells[-1], tr, axes[:-1]):
        legend = cells[0].get_legend()
        _, _, Patch = _matplotlib()
        entries = [*zip(legend.legend_handles, [t.get_text() for t in legend.texts],
                        strict=True),
                   (Patch(color=FALLBACK_KINDS[fallback_runs(tr)[0][2]][1], alpha=0.2, lw=0),
                    "shaded: fallback samples\n(see the strip below)")]
        legend.remove()
        _legend(cells[0], entries)
    what = (f"Stimulation applied to the plant per muscle group (safety-limited, held per "
            f"{1e3 * _sample_dt(tr):.0f} ms sample){_scale_note(top)}")
    return _finish(fig, axes, tr.t, _title(tr, what))


def activations_figure(trace: ClosedLoopTrace) -> Any:
    """Figure of ``activations.png``: the plant's activations a (0..1) per group."""
    _mpl()
    tr = trace
    fig, axes, _, top = _group_panels(tr, tr.a, ylabel="activation (0..1)", step=None,
                                      t=tr.t)
    what = ("Muscle activation a per group (plant, true; 1 = full activation)"
            f"{_scale_note(top)}")
    return _finish(fig, axes, tr.t, _title(tr, what))


# ---------------------------------------------------------------- solve times


def log_ticks(lo: float, hi: float, max_ticks: int) -> list[float]:
    """Tick values for a log axis over [lo, hi]: the 1-2-5 series, thinned to 1-3 and then
    to the decades while there are more than ``max_ticks``; 1..9 per decade if the 1-2-5
    series gives fewer than three."""
    e0, e1 = math.floor(math.log10(lo)) - 1, math.ceil(math.log10(hi)) + 1
    for subs in ((1, 2, 5), (1, 3), (1,)):
        vals = [float(f"{m * 10.0**e:.6g}") for e in range(e0, e1 + 1) for m in subs]
        vals = [v for v in vals if lo <= v <= hi]
        if len(vals) < 3 and subs == (1, 2, 5):
            dense = [float(f"{m * 10.0**e:.6g}") for e in range(e0, e1 + 1)
                     for m in range(1, 10)]
            return [v for v in dense if lo <= v <= hi][: max(max_ticks, 3)]
        if len(vals) <= max_ticks:
            return vals
    return vals


def _plain_number(v: float, _pos: Any = None) -> str:
    """0.5, 1, 2, 20, 0.05: no powers of ten."""
    return f"{v:.6g}" if v >= 1e-4 else f"{v:.1e}"


def _set_log_axis(ax: Any, which: str, lo: float, hi: float, max_ticks: int,
                  also: float | None = None) -> None:
    """A log x or y axis over [lo, hi] with plain-number labels at :func:`log_ticks`, and
    at ``also`` (the deadline) if no tick is within a factor 1.5 of it."""
    from matplotlib.ticker import FixedLocator, FuncFormatter, NullFormatter

    axis = ax.xaxis if which == "x" else ax.yaxis
    (ax.set_xscale if which == "x" else ax.set_yscale)("log")
    (ax.set_xlim if which == "x" else ax.set_ylim)(lo, hi)
    ticks = log_ticks(lo, hi, max_ticks)
    if also is not None and lo <= also <= hi and all(
            max(also / v, v / also) >= 1.5 for v in ticks):
        ticks = sorted([*ticks, also])
    axis.set_major_locator(FixedLocator(ticks))
    axis.set_major_formatter(FuncFormatter(_plain_number))
    axis.set_minor_formatter(NullFormatter())


def timing_scale(values_ms: list[np.ndarray], deadline_ms: float) -> tuple[float, float, bool]:
    """(lo, hi, log) of the timing axes (ms): log when the positive times and the deadline
    span more than a factor 20; hi at most :data:`CLIP_DEADLINES` x the deadline."""
    pos = np.concatenate([v[v > 0] for v in values_ms] + [np.array([deadline_ms])])
    clip = CLIP_DEADLINES * deadline_ms
    top = min(float(pos.max()), clip) if deadline_ms > 0 else float(pos.max())
    top = max(top, deadline_ms)
    lo = float(pos.min())
    if top / lo > 20.0:
        return lo / 1.15, top * 1.15 if top < clip else clip, True
    return 0.0, top * 1.06 if top < clip else clip, False


def _over_note(values: np.ndarray, hi: float) -> tuple[int, str]:
    over = values > hi
    n = int(over.sum())
    if not n:
        return 0, ""
    return n, (f"{_plural(n, 'sample')} above {hi:.3g} ms (off scale), "
               f"max {float(values.max()):.3g} ms")


def solve_times_figure(trace: ClosedLoopTrace) -> Any:
    """Figure of ``solve_times.png``: solve-time histogram (ms) with the deadline, RTI's
    split, solve time against simulated time."""
    _mpl()
    tr = trace
    solve = 1e3 * np.asarray(tr.solve_time_s, float)
    prep = 1e3 * np.asarray(tr.prep_time_s, float)
    feed = 1e3 * np.asarray(tr.feedback_time_s, float)
    split = bool(np.any(prep > 0) or np.any(feed > 0))
    deadline = 1e3 * tr.deadline_s
    fig, axes, cells = _layout([2.2] * (2 if split else 1) + [2.6], sharex=False)
    lo, hi, log = timing_scale([solve, prep, feed] if split else [solve], deadline)
    edges = np.geomspace(lo, hi, 50) if log else np.linspace(lo, hi, 50)
    m = tr.metrics
    st = m["solve_time_s"]
    n_zero = int(np.sum(solve <= 0)) if log else 0

    def hist(ax: Any, v: np.ndarray, **kw: Any) -> Any:
        shown = v[(v > 0) & (v <= hi)] if log else v[v <= hi]
        return ax.hist(shown, bins=edges, **kw)[2]

    def over_marker(ax: Any, v: np.ndarray, colour: str) -> tuple[Any, str] | None:
        n, note = _over_note(v, hi)
        if not n:
            return None
        (h,) = ax.plot([hi], [n], ls="none", marker=">", ms=8, color=colour, clip_on=False,
                       zorder=5)
        return h, note

    ax, cell = axes[0], cells[0]
    bars = hist(ax, solve, color="tab:blue", alpha=0.8)
    entries = [
        (bars[0] if len(bars) else None, f"solve time ({solve.size} samples)"),
        (ax.axvline(deadline, color=_DEADLINE, lw=1.6),
         f"deadline {deadline:g} ms ({_plural(m['deadline_misses'], 'miss', 'misses')})"),
        (ax.axvline(1e3 * st["median"], color="k", lw=1.0, ls="--"),
         f"median {1e3 * st['median']:.2f} ms"),
        (ax.axvline(1e3 * st["p99"], color="k", lw=1.0, ls=":"),
         f"p99 {1e3 * st['p99']:.2f} ms (max {1e3 * st['max']:.2f})"),
    ]
    entries = [e for e in entries if e[0] is not None]
    over = over_marker(ax, solve, "tab:blue")
    if over:
        entries.append(over)
    if n_zero:
        entries.append((ax.plot([], [], ls="none")[0],
                        f"{_plural(n_zero, 'sample')} with no solve (0 ms) not shown"))
    ax.set_ylabel("samples")
    ax.set_title("solve time per sample (the optimiser's wall time)", fontsize=9, loc="left")
    _legend(cell, entries)
    if split:
        ax, cell = axes[1], cells[1]
        h_p = hist(ax, prep, histtype="step", lw=1.6, color="tab:green")
        h_f = hist(ax, feed, histtype="step", lw=1.6, color="tab:purple")
        entries = [
            (h_p[0], f"preparation (linearise, condense, QP set-up), "
                     f"median {np.median(prep):.2f} ms"),
            (h_f[0], f"feedback (QP solve), median {np.median(feed):.2f} ms"),
            (ax.axvline(deadline, color=_DEADLINE, lw=1.6), f"deadline {deadline:g} ms"),
        ]
        for v, colour in ((prep, "tab:green"), (feed, "tab:purple")):
            o = over_marker(ax, v, colour)
            if o:
                entries.append(o)
        ax.set_ylabel("samples")
        ax.set_title("RTI: preparation and feedback phases", fontsize=9, loc="left")
        _legend(cell, entries)
    for a in axes[:-1]:
        a.set_xlabel("time per sample (ms)")
        if log:
            _set_log_axis(a, "x", lo, hi, max_ticks=14, also=deadline)
        else:
            a.set_xlim(lo, hi)
        a.grid(True, alpha=0.3)
    ax, cell = axes[-1], cells[-1]
    shown = np.minimum(solve, hi)
    if log:
        shown = np.where(solve > 0, shown, np.nan)
    entries = [(ax.plot(tr.t_s, shown, color="tab:blue", lw=0.8)[0], "solve time")]
    fb = np.array([bool(f) for f in tr.fallback])
    if fb.any():
        entries.append((ax.plot(tr.t_s[fb], shown[fb], ls="none", marker="x",
                                color=_DEADLINE, ms=5)[0],
                        f"fallback ({_plural(int(fb.sum()), 'sample')})"))
    entries.append((ax.axhline(deadline, color=_DEADLINE, lw=1.6), f"deadline {deadline:g} ms"))
    n_over, note = _over_note(solve, hi)
    if n_over:
        above = solve > hi
        entries.append((ax.plot(tr.t_s[above], np.full(n_over, hi), ls="none", marker="^",
                                ms=6, color="tab:blue", clip_on=False, zorder=5)[0], note))
    if log:
        _set_log_axis(ax, "y", lo, hi, max_ticks=9, also=deadline)
    else:
        ax.set_ylim(lo, hi)
    ax.set_xlabel("simulated time (s)")
    ax.set_ylabel("solve time (ms)")
    ax.set_xlim(float(tr.t_s[0]), float(tr.t[-1]) if tr.t.size > 1 else 1.0)
    ax.set_title("solve time against simulated time", fontsize=9, loc="left")
    ax.grid(True, alpha=0.3)
    _legend(cell, entries)
    fig.suptitle(wrap_title(_title(tr, "Controller timing: solve time per sample (ms) "
                                       f"against the {deadline:g} ms deadline")), fontsize=10)
    return fig


# ---------------------------------------------------------------- files


def plot_angles(trace: ClosedLoopTrace, path: str | Path) -> Path:
    """Write ``angles.png`` (see :func:`angles_figure`); returns the path."""
    return _save(angles_figure(trace), path)


def plot_stimulation(trace: ClosedLoopTrace, path: str | Path) -> Path:
    """Write ``stimulation.png`` (see :func:`stimulation_figure`); returns the path."""
    return _save(stimulation_figure(trace), path)


def plot_activations(trace: ClosedLoopTrace, path: str | Path) -> Path:
    """Write ``activations.png`` (see :func:`activations_figure`); returns the path."""
    return _save(activations_figure(trace), path)


def plot_solve_times(trace: ClosedLoopTrace, path: str | Path) -> Path:
    """Write ``solve_times.png`` (see :func:`solve_times_figure`); returns the path."""
    return _save(solve_times_figure(trace), path)


def plot_trace(trace: ClosedLoopTrace, out_dir: str | Path) -> list[Path]:
    """Write angles.png, stimulation.png, activations.png and solve_times.png into
    ``out_dir`` (created); returns their paths. Raises ModuleNotFoundError naming the
    extra without matplotlib."""
    _mpl()  # fail before creating anything
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    writers = (plot_angles, plot_stimulation, plot_activations, plot_solve_times)
    return [w(trace, out / name) for w, name in zip(writers, PLOT_NAMES, strict=True)]


__all__ = [
    "CLIP_DEADLINES",
    "FALLBACK_KINDS",
    "PLOT_NAMES",
    "activations_figure",
    "angles_figure",
    "fallback_kind",
    "fallback_runs",
    "log_ticks",
    "plot_activations",
    "plot_angles",
    "plot_solve_times",
    "plot_stimulation",
    "plot_trace",
    "solve_times_figure",
    "stimulation_figure",
    "timing_scale",
]
