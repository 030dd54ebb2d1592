"""A closed-loop :class:`~emsmpc.sim.closed_loop.ClosedLoopTrace` as files.

    paths = write_trace(trace, "out/")   # {"npz": trace.npz, "metrics": ..., "summary": ...}

``trace.npz``: every array of :meth:`ClosedLoopTrace.arrays` under its name, the labels
``joint_names`` and ``group_names``, and ``units``, a JSON string mapping each name to
its unit. Two grids: the plant's fine grid (``t``, ``q``, ``qd``, ``a``, ``q_ref``,
``u_applied``; 1 kHz, M rows) and the controller's samples (``t_s``, ``q_meas``,
``qd_meas``, ``u``, the solve times, ``status``, ``fallback``; 50 Hz, K rows; ``u[k]``
is held on [t_s[k], t_s[k] + dt)). ``fallback`` is "" where the fresh solution was used.
Per group: ``thresholds`` (nu,), the recruitment threshold u_thr of the problem model
(NaN: not recorded). Plain numeric and unicode data: ``np.load`` needs no
``allow_pickle``. :func:`read_trace_npz` reads files written before a field existed,
filling it with its default (``thresholds``: NaN per group).

``metrics.json``: ``trace.metrics`` (RMSE and peak error per joint in deg, total
stimulation, threshold switches per second, co-contraction indices, charge per minute,
solve-time quantiles, deadline misses, fallback and status counts) plus
problem, controller, noise, seed, duration, the labels, ``units`` and any extra entries
of the caller; NaN and inf are written as null (strict JSON).

``summary.txt``: :func:`trace_summary_text`, the few lines the CLI prints.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from emsmpc.io.solution_files import _strict, read_npz, write_npz
from emsmpc.sim.closed_loop import ClosedLoopTrace

#: Unit of each array of trace.npz ("1" dimensionless, "label" text).
TRACE_UNITS: dict[str, str] = {
    "t": "s",
    "q": "rad",
    "qd": "rad/s",
    "a": "1",
    "q_ref": "rad",
    "u_applied": "1",
    "t_s": "s",
    "q_meas": "rad",
    "qd_meas": "rad/s",
    "u": "1",
    "solve_time_s": "s",
    "prep_time_s": "s",
    "feedback_time_s": "s",
    "q_min": "rad",
    "q_max": "rad",
    "thresholds": "1",
    "status": "label",
    "fallback": "label",
    "joint_names": "label",
    "group_names": "label",
}
NPZ_NAME = "trace.npz"
METRICS_NAME = "metrics.json"
SUMMARY_NAME = "summary.txt"


def trace_arrays(trace: ClosedLoopTrace) -> dict[str, np.ndarray]:
    """:meth:`ClosedLoopTrace.arrays`, the labels, and ``units`` (a JSON string)."""
    out = dict(trace.arrays())
    out["joint_names"] = np.array(trace.joint_names, dtype=str)
    out["group_names"] = np.array(trace.group_names, dtype=str)
    out["units"] = np.array(json.dumps({k: TRACE_UNITS.get(k, "?") for k in out}))
    return out


def _duration(trace: ClosedLoopTrace) -> float:
    return float(trace.t[-1]) if trace.t.size else 0.0


def trace_metrics(trace: ClosedLoopTrace, extra: Mapping[str, Any] | None = None
                  ) -> dict[str, Any]:
    """The content of metrics.json (strict JSON: NaN and inf are None)."""
    d: dict[str, Any] = {
        "problem": trace.problem,
        "controller": trace.controller,
        "noise": trace.noise,
        "seed": trace.seed,
        "duration_s": _duration(trace),
        "joint_names": list(trace.joint_names),
        "group_names": list(trace.group_names),
        **trace.metrics,
        "units": {
            "metrics": "in the key names: _deg deg, _s s (solve_time_s, prep_time_s and "
                       "feedback_time_s hold median/p99/max in s); total_stimulation_s is "
                       "the time integral of u summed over the groups (s); counts are samples; "
                       "switches_per_s: recruitment-threshold crossings of the commands per "
                       "second (1/s); co_contraction: index 2 sum min(a1, a2) / sum(a1 + a2) "
                       "per antagonist pair (1); charge_uc_per_min: uC per minute, one phase "
                       "per pulse",
            "arrays": {k: v for k, v in TRACE_UNITS.items()},
        },
    }
    if extra:
        d.update(extra)
    return _strict(d)


def _ms(value: float) -> str:
    return f"{1e3 * value:.2f}" if math.isfinite(value) else "n/a"


def trace_summary_text(trace: ClosedLoopTrace) -> str:
    """A short human summary: tracking, stimulation, solve times, fallbacks."""
    m = trace.metrics
    dt = float(trace.t_s[1] - trace.t_s[0]) if trace.t_s.size > 1 else float("nan")
    steps = m.get("steps", len(trace.status))
    lines = [
        f"{trace.problem} closed loop, controller {trace.controller}, noise {trace.noise}"
        f"{', measured through IMUs and IMU inverse kinematics' if trace.sensing == 'imu' else ''}"
        f", seed {trace.seed}: {_duration(trace):g} s simulated ({steps} samples of "
        f"{1e3 * dt:g} ms) in {trace.wall_time_s:.1f} s wall time",
        "tracking (true plant angle vs reference, deg):",
    ]
    width = max([len("overall"), *(len(j) for j in trace.joint_names)])
    lines.append(f"  {'joint':<{width}}   RMSE   peak")
    for j in trace.joint_names:
        lines.append(f"  {j:<{width}} {m['rmse_deg'][j]:6.2f} {m['peak_error_deg'][j]:6.2f}")
    if len(trace.joint_names) > 1:
        lines.append(f"  {'overall':<{width}} {m['rmse_deg_overall']:6.2f}")
    dt_fine = float(trace.t[1] - trace.t[0]) if trace.t.size > 1 else 0.0
    per_group = np.sum(trace.u_applied, axis=0) * dt_fine
    groups = ", ".join(f"{g} {v:.2f}" for g, v in zip(trace.group_names, per_group, strict=True))
    lines.append(f"total stimulation (integral of u): {m['total_stimulation_s']:.2f} s "
                 f"({groups})")
    lines.extend(_comfort_lines(trace))
    st, deadline = m["solve_time_s"], m["deadline_s"]
    misses = m["deadline_misses"]
    lines.append(
        f"solve time (ms): median {_ms(st['median'])}, p99 {_ms(st['p99'])}, max "
        f"{_ms(st['max'])}; deadline {_ms(deadline)} ms: {misses} miss{'es' if misses != 1 else ''}"
        f" ({100.0 * misses / max(steps, 1):.1f} % of samples)"
    )
    prep, feed = m["prep_time_s"], m["feedback_time_s"]
    if np.any(trace.prep_time_s > 0) or np.any(trace.feedback_time_s > 0):
        lines.append(
            f"  RTI split (ms): preparation median {_ms(prep['median'])} / max "
            f"{_ms(prep['max'])}, feedback median {_ms(feed['median'])} / max {_ms(feed['max'])}"
        )
    lat, comp = m.get("latency_s"), m.get("compute_per_sample_s")
    if lat is not None and comp is not None:
        lines.append(
            f"  measurement to command (ms): median {_ms(lat['median'])}, p99 "
            f"{_ms(lat['p99'])}; compute per sample (with the preparation after the "
            f"command) median {_ms(comp['median'])}, p99 {_ms(comp['p99'])}")
    info = trace.controller_info
    applied = m.get("applied_latency_s", {})
    delay_line = (f"delays (ms): plant {1e3 * m.get('plant_delay_s', 0.0):.1f}, "
                  f"compensated by the controller {1e3 * float(info.get('delay_s', 0.0)):.1f}")
    if applied and math.isfinite(applied.get("median", math.nan)) and applied["max"] > 0:
        delay_line += (f", commands reached the plant after a latency of median "
                       f"{_ms(applied['median'])} / max {_ms(applied['max'])}")
    est = m.get("delay_estimate_s")
    if est:
        delay_line += (f"; estimated online from {1e3 * est['configured']:.1f}: "
                       f"{1e3 * est['final']:.1f} at the end (median over the second half "
                       f"{1e3 * est['median_second_half']:.1f})")
    lines.append(delay_line)
    fallbacks = m["fallbacks"]
    total = sum(fallbacks.values())
    if total:
        detail = ", ".join(f"{k} {v}" for k, v in sorted(fallbacks.items()))
        lines.append(f"fallbacks: {total} of {steps} samples ({detail})")
    else:
        lines.append(f"fallbacks: none (0 of {steps} samples)")
    statuses = ", ".join(f"{k} {v}" for k, v in sorted(m["statuses"].items()))
    lines.append(f"statuses: {statuses}")
    info = m.get("controller_info", {})
    if "linearisation_status" in info:
        status = info["linearisation_status"]
        how = {"compiled": "generated C, compiled for this run",
               "cached": "generated C, from the cache"}.get(
            status, f"CasADi's virtual machine ({status}): slower than generated C")
        if status.startswith("c-step"):  # emsmpc.embedded.qp_backend: QP and all in C
            how = "the compiled C step" + status.removeprefix("c-step")
        lines.append(f"linearisation: {how}")
    if m.get("verdict", "ok") != "ok":
        banner = "FAILED RUN: " + "; ".join(m["verdict_reasons"])
        lines = [banner, *lines, banner]
    return "\n".join(lines)


def _num(value: float, fmt: str) -> str:
    return format(value, fmt) if math.isfinite(value) else "n/a"


def _comfort_lines(trace: ClosedLoopTrace) -> list[str]:
    """Switching (worst channel first), co-contraction per pair, charge per minute."""
    m = trace.metrics
    lines = []
    sw = m.get("switches_per_s")
    if sw:
        ranked = sorted(sw.items(), key=lambda kv: -kv[1] if math.isfinite(kv[1]) else 0.0)
        worst, rate = ranked[0]
        rest = ", ".join(f"{g} {_num(v, '.2f')}" for g, v in ranked[1:])
        if not math.isfinite(rate):
            lines.append("threshold switches: n/a (the trace has no recruitment thresholds)")
        else:
            lines.append(f"threshold switches (on/off across u_thr, per s): worst {worst} "
                         f"{rate:.2f}/s" + (f" ({rest})" if rest else ""))
    vol = m.get("volitional")
    if vol:
        parts = ", ".join(f"{g} mean {v['mean']:.3f}" + (
            f" (EMG estimate {v['emg_mean']:.3f}, RMS error {v['emg_rms_error']:.3f})"
            if v.get("emg_mean") is not None else "") for g, v in vol.items())
        lines.append(f"the subject's own activation: {parts}")
    info = m.get("controller_info", {})
    if "recruitment" in info:
        hold = float(info.get("hold_s", 0.0))
        lines.append(
            f"comfort: {info['recruitment']} recruitment curve; "
            + (f"channels held at threshold for {hold:g} s after their last use"
               if hold > 0 else "no threshold hold")
            + ("; reciprocal inhibition" if info.get("reciprocal") else "")
            + (f"; co-activation cost {info['coactivation']:g}"
               if info.get("coactivation") else ""))
    cci = m.get("co_contraction")
    if cci:
        pairs = ", ".join(f"{j} {v:.3f}" for j, v in cci.items())
        lines.append(f"co-contraction index (0 none, 1 identical activations): {pairs}"
                     + (f"; mean {m['co_contraction_mean']:.3f}"
                        + (f", pooled {m['co_contraction_pooled']:.3f}"
                           if "co_contraction_pooled" in m else "")
                        if len(cci) > 1 else ""))
    charge = m.get("charge_uc_per_min")
    if charge and not math.isfinite(m["charge_uc_per_min_total"]):
        lines.append("charge delivered: n/a (the trace has no device profile)")
    elif charge:
        groups = ", ".join(f"{g} {_num(v, '.0f')}" for g, v in charge.items())
        lines.append(f"charge delivered (one phase per pulse): "
                     f"{_num(m['charge_uc_per_min_total'], '.0f')} uC/min in total ({groups})")
    return lines


def read_trace_npz(path: str | Path) -> dict[str, np.ndarray]:
    """The arrays of a ``trace.npz`` by name (``units`` a 0-d JSON string); a field the
    file predates takes its default: ``thresholds`` NaN per group."""
    arrays = read_npz(path)
    if "thresholds" not in arrays:
        n = arrays["group_names"].size if "group_names" in arrays else (
            arrays["u"].shape[1] if "u" in arrays and arrays["u"].ndim == 2 else 0)
        arrays["thresholds"] = np.full(n, np.nan)
    return arrays


def write_trace(
    trace: ClosedLoopTrace,
    out_dir: str | Path,
    *,
    extra: Mapping[str, Any] | None = None,
) -> dict[str, Path]:
    """Write ``trace.npz``, ``metrics.json`` and ``summary.txt`` into ``out_dir``
    (created). ``extra``: further JSON-ready entries for metrics.json (the CLI adds the
    subject file and the solver). Returns {"npz": path, "metrics": path, "summary": path}.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    npz = out / NPZ_NAME
    write_npz(npz, trace_arrays(trace))
    metrics = out / METRICS_NAME
    metrics.write_text(
        json.dumps(trace_metrics(trace, extra), indent=1, allow_nan=False) + "\n"
    )
    summary = out / SUMMARY_NAME
    summary.write_text(trace_summary_text(trace) + "\n")
    return {"npz": npz, "metrics": metrics, "summary": summary}


__all__ = [
    "METRICS_NAME",
    "NPZ_NAME",
    "SUMMARY_NAME",
    "TRACE_UNITS",
    "read_trace_npz",
    "trace_arrays",
    "trace_metrics",
    "trace_summary_text",
    "write_trace",
]
