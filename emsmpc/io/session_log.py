"""Read a session log of the real-time runner (:mod:`emsmpc.runtime.session_log`) back
as a :class:`~emsmpc.sim.closed_loop.ClosedLoopTrace`, for the existing trace tools
(``write_trace``, ``plot_trace``, ``trace_summary_text``).

    log = read_session_log("out/session.jsonl")
    log.trace.metrics["rmse_deg"], log.end["stop_reason"], log.dropped_lines

The trace's "fine grid" is the sample grid (one row per step record, run and ramp): q,
qd and a are the simulated plant's true state when the log has it (``--source sim``),
else the measured q and qd and the controller's estimated activations (NaN without an
estimate): on a real leg the true angle is not known. ``u_applied`` is the command
sent at each step. A log whose process was killed has no end record and may end in a
partial line: that line is dropped (``dropped_lines``), and ``end`` is None.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from emsmpc.errors import ConfigError
from emsmpc.io.opensim import opensim_columns
from emsmpc.io.orientation_files import write_motion
from emsmpc.models.chain import HIP_CONVENTION
from emsmpc.models.muscle import DeviceProfile
from emsmpc.sim.closed_loop import ClosedLoopTrace, metrics


@dataclass
class SessionLog:
    """A parsed session log: the header, the step records, the end record (None when the
    session did not end normally), lines that did not parse, and the trace."""

    header: dict[str, Any]
    records: list[dict[str, Any]]
    end: dict[str, Any] | None
    dropped_lines: int
    trace: ClosedLoopTrace
    path: Path = field(default_factory=Path)

    @property
    def hip_angles_are_isb(self) -> bool:
        """Whether the hip angles are ISB / OpenSim's (logs of format version 2 on);
        True too for a log with no hip joint among its free joints (the knee and the
        ankle never changed)."""
        hips = {"hip_flexion", "hip_abduction", "hip_rotation"}
        return (self.header.get("hip_convention") == HIP_CONVENTION
                or not hips & set(self.header.get("joint_names", ())))


def write_session_motion(path: str | Path, log: SessionLog) -> Path:
    """The measured joint angles of a session as an OpenSim motion file (degrees, the
    locked joints at their angles), for review in OpenSim next to its models.

    ConfigError for a log written before the hip angles were ISB / OpenSim's (its hip
    angles mean other motions away from the seated pose, so they cannot be written
    under OpenSim's names)."""
    if not log.hip_angles_are_isb:
        raise ConfigError(
            f"session log {log.path}: its hip angles predate the ISB / OpenSim convention "
            "(format version 1, the paper's hip order): no OpenSim motion file from it")
    trace = log.trace
    cols = opensim_columns(trace.joint_names, trace.q_meas,
                           locked=log.header.get("locked") or {})
    keep = np.isfinite(trace.t_s) & np.all(np.isfinite(np.column_stack(list(cols.values()))),
                                           axis=1)
    t = trace.t_s[keep]
    if t.size == 0:
        raise ConfigError(f"session log {log.path}: no step with valid joint angles")
    return write_motion(path, t, {k: v[keep] for k, v in cols.items()}, in_degrees=True,
                        name="session")


def _floats(rows: list[Any], n: int) -> np.ndarray:
    """(len(rows), n) with None -> NaN."""
    out = np.full((len(rows), n), np.nan)
    for i, r in enumerate(rows):
        if r is not None:
            out[i] = [np.nan if v is None else v for v in r]
    return out


def _column(records: list[dict[str, Any]], key: str) -> np.ndarray:
    return np.array([np.nan if r.get(key) is None else float(r[key]) for r in records])


def read_session_log(path: str | Path) -> SessionLog:
    """Parse ``path`` (JSON lines: header, step records, end); ConfigError if it is not
    a session log (no header) or a line other than the last does not parse."""
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError as exc:
        raise ConfigError(f"session log {str(path)!r} cannot be read: {exc}") from None
    header, end, records, dropped = None, None, [], 0
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            if i == len(lines) - 1:  # the line being written when the process died
                dropped += 1
                continue
            raise ConfigError(f"session log {path}: line {i + 1} is not JSON") from None
        kind = rec.get("type")
        if kind == "header":
            header = rec
        elif kind == "step":
            records.append(rec)
        elif kind == "end":
            end = rec
    if header is None or header.get("format") != "emsmpc-session-log":
        raise ConfigError(f"session log {path}: no emsmpc session-log header on line 1")
    return SessionLog(header, records, end, dropped, _trace(header, records, end), path)


def _trace(header: dict[str, Any], records: list[dict[str, Any]],
           end: dict[str, Any] | None) -> ClosedLoopTrace:
    joints, groups = tuple(header["joint_names"]), tuple(header["group_names"])
    nq, nu = len(joints), len(groups)
    t = _column(records, "t")
    q_meas = _floats([r.get("q") for r in records], nq)
    qd_meas = _floats([r.get("qd") for r in records], nq)
    truth = [r.get("true") for r in records]
    if records and all(x is not None for x in truth):
        q = _floats([x["q"] for x in truth], nq)
        qd = _floats([x["qd"] for x in truth], nq)
        a = _floats([x["a"] for x in truth], nu)
    else:
        q, qd = q_meas, qd_meas
        a = _floats([r["x_hat"][2 * nq:2 * nq + nu] if r.get("x_hat") else None
                     for r in records], nu)
    u = _floats([r.get("u") for r in records], nu)
    wall = _column(records, "wall")
    device = header.get("device")
    trace = ClosedLoopTrace(
        problem=str(header.get("problem", "?")), controller=str(header.get("controller", "?")),
        noise=f"session ({header.get('source', '?')})", seed=0, joint_names=joints,
        group_names=groups, q_min=np.asarray(header["q_min"], float),
        q_max=np.asarray(header["q_max"], float), deadline_s=float(header["budget_s"]),
        t=t, q=q, qd=qd, a=a, q_ref=_floats([r.get("q_ref") for r in records], nq),
        u_applied=u, t_s=t, q_meas=q_meas, qd_meas=qd_meas, u=u,
        solve_time_s=_column(records, "solve_time_s"),
        prep_time_s=_column(records, "prep_time_s"),
        feedback_time_s=_column(records, "feedback_time_s"),
        latency_s=_column(records, "latency_s"),
        status=[str(r.get("status")) for r in records],
        fallback=[r.get("fallback") for r in records],
        wall_time_s=float(wall[-1] - header["wall_start"]) if records else 0.0,
        device=DeviceProfile(**device) if device else None,
        thresholds=np.asarray(header.get("thresholds", [np.nan] * nu), float),
        applied_latency_s=_column(records, "sent_s"),
    )
    trace.metrics = metrics(trace)
    sent = trace.applied_latency_s[np.isfinite(trace.applied_latency_s)]
    trace.metrics["session"] = {
        "stop_reason": end.get("stop_reason") if end else None,
        "message": end.get("message") if end else "no end record: the process did not stop "
                                                     "normally",
        "steps": sum(r.get("phase") == "run" for r in records),
        "lower_steps": sum(r.get("phase") == "lower" for r in records),
        "ramp_steps": sum(r.get("phase") == "ramp" for r in records),
        "end_path": end.get("end_path") if end else None,
        "end_note": end.get("end_note") if end else None,
        "end_s": end.get("end_s") if end else None,
        "end_peak_speed_rad_s": end.get("end_peak_speed_rad_s") if end else None,
        "misses": int(records[-1].get("misses", 0)) if records else 0,
        "send_offset_s": {"median": float(np.median(sent)) if sent.size else None,
                          "p99": float(np.percentile(sent, 99)) if sent.size else None,
                          "max": float(np.max(sent)) if sent.size else None},
    }
    return trace


__all__ = ["SessionLog", "read_session_log"]
