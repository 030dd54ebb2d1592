"""The closed-loop test of a problem: one short loop you can copy.

    trace = closed_loop(problem, controller, ClosedLoopSettings(noise="imu"), seed=0)
    print(trace.metrics["rmse_deg"])

Each sample: the plant's sensor reading goes to ``controller.step``; the command's
(already safety-limited) stimulation drives the plant for one sample, integrated with
CVODES on its 1 kHz output grid. Metrics are computed on that fine grid.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from emsmpc.controllers.base import Command, Controller
from emsmpc.models.muscle import DeviceProfile
from emsmpc.ocp.problems import Problem, samples_for
from emsmpc.sim.comfort import (
    antagonist_pairs,
    charge_per_minute_uc,
    co_contraction_index,
    pooled_co_contraction_index,
    threshold_switches,
)
from emsmpc.sim.plant import Plant
from emsmpc.sim.scenario import ClosedLoopSettings, NoiseCase, noise_case
from emsmpc.sim.volitional import EmgInTheLoop, volitional_profile


@dataclass
class ClosedLoopTrace:
    """Everything a closed-loop run produced (SI; ``*_deg`` in the metrics only).

    Fine grid (plant output, 1 kHz): t (M,), q, qd (M, nq), a (M, nu), q_ref (M, nq),
    u_applied (M, nu). Samples (controller, 50 Hz): t_s (K,), q_meas, qd_meas (K, nq),
    u (K, nu), solve_time_s, prep_time_s, feedback_time_s (K,), status, fallback (K,).
    Per group: thresholds (nu,), the intensity u_thr below which the problem model's
    recruitment curve recruits nothing (None: not recorded, e.g. an old trace; the
    switching metrics are then NaN).
    """

    problem: str
    controller: str
    noise: str
    seed: int
    joint_names: tuple[str, ...]
    group_names: tuple[str, ...]
    q_min: np.ndarray
    q_max: np.ndarray
    deadline_s: float
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    a: np.ndarray
    q_ref: np.ndarray
    u_applied: np.ndarray
    t_s: np.ndarray
    q_meas: np.ndarray
    qd_meas: np.ndarray
    u: np.ndarray
    solve_time_s: np.ndarray
    prep_time_s: np.ndarray
    feedback_time_s: np.ndarray
    status: list[str]
    fallback: list[str | None]
    wall_time_s: float
    metrics: dict[str, Any] = field(default_factory=dict)
    device: DeviceProfile | None = None  # how u maps to mA and us on the stimulator
    sensing: str = "joint"  # "joint": a joint sensor; "imu": synthetic IMUs and the IK
    plant_delay_s: float = 0.0  # the plant's stimulation-to-activation delay, s
    applied_latency_s: np.ndarray | None = None  # (K,) when each command reached the plant
    prep_early: np.ndarray | None = None  # (K,) bool: the preparation ran before the sample
    latency_s: np.ndarray | None = None  # (K,) measurement-to-command time of each sample
    controller_info: dict[str, Any] = field(default_factory=dict)  # controller.info
    thresholds: np.ndarray | None = None  # (nu,) recruitment threshold u_thr per group
    delay_estimate_s: np.ndarray | None = None  # (K,) the delay the controller compensated
    a_vol: np.ndarray | None = None  # (K, nu) the subject's own activation per group
    volitional_measured: np.ndarray | None = None  # (K, nu) what the EMG path gave

    def threshold_array(self) -> np.ndarray:
        """(nu,) the recruitment thresholds, NaN where not recorded."""
        if self.thresholds is None:
            return np.full(len(self.group_names), np.nan)
        return np.asarray(self.thresholds, dtype=float).reshape(-1)

    def arrays(self) -> dict[str, np.ndarray]:
        """The numeric arrays, for an NPZ file."""
        names = ("t", "q", "qd", "a", "q_ref", "u_applied", "t_s", "q_meas", "qd_meas", "u",
                 "solve_time_s", "prep_time_s", "feedback_time_s", "q_min", "q_max")
        out = {n: np.asarray(getattr(self, n)) for n in names}
        out["latency_s"] = np.asarray(self.latency_s if self.latency_s is not None
                                      else np.zeros(len(self.status)))
        out["thresholds"] = self.threshold_array()
        for name in ("a_vol", "volitional_measured"):
            if getattr(self, name) is not None:
                out[name] = np.asarray(getattr(self, name))
        out["delay_estimate_s"] = np.asarray(self.delay_estimate_s if self.delay_estimate_s
                                             is not None else np.full(len(self.status),
                                                                      np.nan))
        out["status"] = np.array(self.status)
        out["fallback"] = np.array([f or "" for f in self.fallback])
        return out


#: A run in which more than this fraction of the samples fell back (a shifted old plan, a
#: ramp-down, a stop) did not run as designed: its verdict is "failed".
FALLBACK_DOMINATED_FRACTION = 0.5


def _quantiles(x: np.ndarray) -> dict[str, float]:
    if x.size == 0:
        return {"median": float("nan"), "p99": float("nan"), "max": float("nan")}
    return {"median": float(np.median(x)), "p99": float(np.percentile(x, 99)),
            "max": float(np.max(x))}


def _nan_reduce(fn: Callable[[np.ndarray], Any], values: np.ndarray) -> float:
    """fn over the finite values, NaN if there are none."""
    finite = values[np.isfinite(values)]
    return float(fn(finite)) if finite.size else float("nan")


def comfort_metrics(trace: ClosedLoopTrace) -> dict[str, Any]:
    """How bearable the stimulation was (:mod:`emsmpc.sim.comfort`):

    - ``switches_per_s``: group -> 1/s, crossings of the group's recruitment threshold
      by the 50 Hz commands ``trace.u`` (either way) per second of the run;
      ``switches_per_s_max`` the worst channel (NaN without thresholds).
    - ``co_contraction``: joint -> co-contraction index 2 sum min(a1, a2) / sum(a1 + a2)
      of the plant's activations of each stimulated agonist/antagonist pair;
      ``co_contraction_mean`` their mean (NaN without a pair); ``co_contraction_pooled``
      the index of all pairs taken together (2 sum over pairs and samples of min(a1, a2)
      / the sum of a1 + a2): the co-contracted share of all the activation, in which a
      joint weighs by how much it is stimulated (the mean weighs a pair barely used,
      where two small activations overlap in proportion, as much as the knee).
    - ``charge_uc_per_min``: group -> uC/min of one phase per pulse at the device's
      frequency, over the applied stimulation on the 1 kHz grid;
      ``charge_uc_per_min_total`` their sum (NaN without a device profile).
    """
    groups = trace.group_names
    nu = len(groups)
    dt = float(trace.t_s[1] - trace.t_s[0]) if trace.t_s.size > 1 else (
        float(trace.t[-1] - trace.t_s[0]) if trace.t.size > 1 and trace.t_s.size else 0.0)
    if trace.u.size and dt > 0:
        sw = threshold_switches(trace.u, trace.threshold_array(), dt)
    else:
        sw = np.where(np.isnan(trace.threshold_array()), np.nan, 0.0)
    pairs = antagonist_pairs(groups)
    cci = {joint: co_contraction_index(trace.a[:, i], trace.a[:, j]) for joint, i, j in pairs}
    pooled = pooled_co_contraction_index(trace.a, pairs) if pairs else float("nan")
    if trace.device is not None:
        charge = charge_per_minute_uc(trace.u_applied, trace.t, trace.device)
    else:
        charge = np.full(nu, np.nan)
    return {
        "switches_per_s": {g: float(v) for g, v in zip(groups, sw, strict=True)},
        "switches_per_s_max": _nan_reduce(np.max, sw),
        "co_contraction": cci,
        "co_contraction_mean": _nan_reduce(np.mean, np.array(list(cci.values()), float)),
        "co_contraction_pooled": pooled,
        "charge_uc_per_min": {g: float(v) for g, v in zip(groups, charge, strict=True)},
        "charge_uc_per_min_total": float(np.sum(charge)) if nu else 0.0,
    }


def metrics(trace: ClosedLoopTrace, settle_s: float = 0.0) -> dict[str, Any]:
    """RMSE and peak error per joint (deg, after ``settle_s``), total stimulation (s),
    the comfort of the stimulation over the whole run (:func:`comfort_metrics`:
    threshold switches per second, co-contraction index per antagonist pair, charge per
    minute), solve-time quantiles (s), fallback counts and fraction, deadline misses,
    and the run's verdict: "failed" when more than :data:`FALLBACK_DOMINATED_FRACTION`
    of the samples fell back (the controller did not run as designed, whatever the
    tracking), else "ok"; ``verdict_reasons`` says why; ``notes`` what is worth knowing
    but no failure (a linearisation that ran in CasADi's VM instead of generated C)."""
    keep = trace.t >= settle_s
    err = trace.q[keep] - trace.q_ref[keep]
    rmse = np.degrees(np.sqrt(np.mean(err**2, axis=0)))
    peak = np.degrees(np.abs(err).max(axis=0))
    dt_fine = float(trace.t[1] - trace.t[0]) if trace.t.size > 1 else 0.0
    fallbacks = Counter(f for f in trace.fallback if f)
    steps = len(trace.status)
    n_fallback = sum(fallbacks.values())
    fraction = n_fallback / steps if steps else 0.0
    reasons, notes = [], []
    if fraction > FALLBACK_DOMINATED_FRACTION:
        top = ", ".join(f"{k} {v}" for k, v in fallbacks.most_common())
        reasons.append(f"dominated by fallbacks: {n_fallback} of {steps} samples "
                       f"({100 * fraction:.0f} %) did not use a fresh solution ({top})")
    if trace.controller_info.get("compile_fell_back"):
        lin = trace.controller_info.get("linearisation_status")
        notes.append(f"the linearisation ran in CasADi's virtual machine ({lin}), slower "
                     "than generated C")
    return {
        "verdict": "failed" if reasons else "ok",
        "verdict_reasons": reasons,
        "notes": notes,
        "rmse_deg": {j: float(v) for j, v in zip(trace.joint_names, rmse, strict=True)},
        "rmse_deg_overall": float(math.sqrt(np.mean(rmse**2))),
        "peak_error_deg": {j: float(v) for j, v in zip(trace.joint_names, peak, strict=True)},
        "total_stimulation_s": float(np.sum(trace.u_applied) * dt_fine),
        **comfort_metrics(trace),
        "solve_time_s": _quantiles(trace.solve_time_s),
        "prep_time_s": _quantiles(trace.prep_time_s),
        "feedback_time_s": _quantiles(trace.feedback_time_s),
        # Measurement to command (what delays the stimulation), apart from the compute
        # per sample (that plus the preparation done after the command went out).
        "latency_s": _quantiles(_latency(trace)),
        "compute_per_sample_s": _quantiles(_latency(trace) + _prepared_early(trace)),
        "plant_delay_s": trace.plant_delay_s,
        "delay_estimate_s": _delay_estimate(trace),
        "volitional": _volitional(trace),
        "applied_latency_s": _quantiles(trace.applied_latency_s
                                        if trace.applied_latency_s is not None
                                        else np.zeros(0)),
        "deadline_s": trace.deadline_s,
        "deadline_misses": int(np.sum(trace.solve_time_s > trace.deadline_s)),
        "fallbacks": dict(fallbacks),
        "fallback_fraction": fraction,
        "statuses": dict(Counter(trace.status)),
        "steps": steps,
        "settle_s": settle_s,
        "wall_time_s": trace.wall_time_s,
        "controller_info": dict(trace.controller_info),
    }


def _delay_estimate(trace: ClosedLoopTrace) -> dict[str, float] | None:
    """The compensated delay (s) at the end and its median over the second half of the
    run, for a controller that estimates it online (else None)."""
    est = trace.delay_estimate_s
    if est is None or not trace.controller_info.get("delay_estimation"):
        return None
    est = np.asarray(est, dtype=float)
    return {"final": float(est[-1]), "median_second_half": float(np.median(est[est.size // 2:])),
            "configured": float(trace.controller_info.get("delay_s", math.nan))}


def _volitional(trace: ClosedLoopTrace) -> dict[str, dict[str, float | None]] | None:
    """Per group with a volitional activity: its mean activation and, with the EMG path,
    the mean of the EMG estimate and its RMS error (samples with an estimate)."""
    if trace.a_vol is None:
        return None
    out: dict[str, dict[str, float | None]] = {}
    for k, g in enumerate(trace.group_names):
        a = trace.a_vol[:, k]
        if not np.any(a > 0):
            continue
        row: dict[str, float | None] = {"mean": float(np.mean(a)), "emg_mean": None,
                                        "emg_rms_error": None}
        if trace.volitional_measured is not None:
            est = trace.volitional_measured[:, k]
            ok = np.isfinite(est)
            if ok.any():
                row["emg_mean"] = float(np.mean(est[ok]))
                row["emg_rms_error"] = float(np.sqrt(np.mean((est[ok] - a[ok]) ** 2)))
        out[g] = row
    return out


def _latency(trace: ClosedLoopTrace) -> np.ndarray:
    """(K,) s, measurement to command (zeros for a trace that did not record it)."""
    return trace.latency_s if trace.latency_s is not None else np.zeros(len(trace.status))


def _prepared_early(trace: ClosedLoopTrace) -> np.ndarray:
    """(K,) the preparation time of each sample that ran before its measurement (the
    RTI split), 0 where the step prepared inline (then it is inside the latency)."""
    early = trace.prep_early if trace.prep_early is not None else np.zeros(len(trace.status))
    return np.where(early, trace.prep_time_s, 0.0)


def closed_loop(
    problem: Problem,
    controller: Controller,
    settings: ClosedLoopSettings | None = None,
    *,
    plant: Plant | None = None,
    duration: float | None = None,
    seed: int = 0,
    noise: NoiseCase | str | None = None,
    progress: Callable[[int, int, Command], None] | None = None,
) -> ClosedLoopTrace:
    """Run ``controller`` on the problem's closed-loop test plant and return the trace
    with its metrics.

    Args:
        problem: the optimal-control problem (model, reference, sample time).
        controller: anything with ``reset(x0)`` and ``step(t, measurement) -> Command``.
        settings: the test (plant mismatch, sensor noise, duration); default
            :class:`~emsmpc.sim.scenario.ClosedLoopSettings`.
        plant: a plant to use instead of ``Plant.from_problem(problem, settings)``.
        duration: s, overrides ``settings.duration``.
        seed: of the sensor noise.
        noise: a noise case (or its name) overriding ``settings.noise``.
        progress: called after every sample with (k, K, command).
    """
    settings = settings or ClosedLoopSettings()
    if duration is not None or noise is not None:
        settings = replace(settings, duration=settings.duration if duration is None
                           else duration, noise=settings.noise if noise is None
                           else noise_case(noise))
    dt = problem.dt
    K = samples_for(settings.duration, dt)
    plant = plant or Plant.from_problem(problem, settings, seed=seed)
    plant.reset(problem.x0)
    controller.reset(problem.x0)
    m = plant.model
    nq, nu = m.nq, m.nu
    fine_t, fine_x, fine_u = [np.array([0.0])], [plant.x[None, :]], [np.zeros((1, nu))]
    t_s, qm, qdm, us = np.zeros(K), np.zeros((K, nq)), np.zeros((K, nq)), np.zeros((K, nu))
    solve, prep, feed = np.zeros(K), np.zeros(K), np.zeros(K)
    latency, applied, early = np.zeros(K), np.zeros(K), np.zeros(K, dtype=bool)
    tau_hat = np.full(K, np.nan)
    # The subject's own activity, and the EMG path that measures it.
    e_vol, a_vol = volitional_profile(problem, settings.volitional, dt * np.arange(K))
    emg = (EmgInTheLoop(m, problem.model.device.frequency_hz, seed=seed)
           if settings.emg else None)
    vol_meas = np.full((K, m.n_stim), np.nan) if emg is not None else None
    v_now = None
    prepare = getattr(controller, "prepare", None)
    prepared_for_next = False
    status: list[str] = []
    fallback: list[str | None] = []
    t_start = time.perf_counter()
    for k in range(K):
        t = k * dt
        meas = plant.measure()
        if v_now is not None:
            meas = replace(meas, volitional=v_now)
            vol_meas[k] = v_now
        cmd = controller.step(t, meas)
        early[k] = prepared_for_next
        latency[k] = cmd.latency_s
        applied[k] = (cmd.latency_s if settings.compute_latency == "measured"
                      else float(settings.compute_latency))
        if settings.volitional:
            plant.set_volitional(a_vol[k])
        step = plant.step(cmd.u, latency_s=applied[k])
        if emg is not None:
            v_now = emg.sample(t, dt, step.t, step.x[:, m.slices()["a"]], step.u_applied,
                               e_vol[k])
        tau_hat[k] = getattr(controller, "delay_estimate_s", math.nan)
        # The real RTI split: what needs no measurement runs now, after the command
        # went out, before the next sample's measurement.
        prepared_for_next = prepare is not None and prepare((k + 1) * dt) > 0.0
        fine_t.append(step.t)
        fine_x.append(step.x)
        fine_u.append(step.u_applied)
        t_s[k], qm[k], qdm[k], us[k] = t, meas.q, meas.qd, cmd.u
        solve[k], prep[k], feed[k] = cmd.solve_time_s, cmd.prep_time_s, cmd.feedback_time_s
        status.append(cmd.status.value)
        fallback.append(cmd.fallback_reason.value if cmd.fallback_reason else None)
        if progress is not None:
            progress(k, K, cmd)
    wall = time.perf_counter() - t_start
    t_f = np.concatenate(fine_t)
    x_f = np.vstack(fine_x)
    sl = m.slices()
    q_ref, _, _ = problem.reference(t_f)
    trace = ClosedLoopTrace(
        problem=problem.name,
        controller=getattr(controller, "name", type(controller).__name__),
        noise=plant.sensor.noise.name if plant.sensor is not None else "none",
        seed=seed,
        joint_names=m.free_joints,
        group_names=m.stimulated,
        q_min=problem.q_min,
        q_max=problem.q_max,
        deadline_s=float(getattr(controller, "deadline_s", dt)),
        t=t_f, q=x_f[:, sl["q"]], qd=x_f[:, sl["qd"]], a=x_f[:, sl["a"]], q_ref=q_ref,
        u_applied=np.vstack(fine_u), t_s=t_s, q_meas=qm, qd_meas=qdm, u=us,
        solve_time_s=solve, prep_time_s=prep, feedback_time_s=feed, latency_s=latency,
        status=status, fallback=fallback, wall_time_s=wall, device=problem.model.device,
        controller_info=dict(getattr(controller, "info", {})),
        sensing=getattr(plant.sensor, "kind", "joint"),
        plant_delay_s=plant.delay_steps * plant.output_dt,
        applied_latency_s=applied, prep_early=early, delay_estimate_s=tau_hat,
        a_vol=a_vol if settings.volitional else None, volitional_measured=vol_meas,
        thresholds=np.array([problem.model.muscles[g].u_thr for g in m.stimulated]),
    )
    trace.metrics = metrics(trace)
    return trace
