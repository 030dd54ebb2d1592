"""Static reachability: can the stimulated muscles hold the exercise reference at all?

Before a session it is worth knowing whether an exercise is reachable for a subject:
whether, along the reference, the torque the muscles would have to supply stays within
what fully stimulated muscle can give. :func:`check_reachability` answers this without
any optimisation, from the model's inverse dynamics and the muscles' torque factors.

    from emsmpc.ocp import problems
    from emsmpc.ocp.reachability import check_reachability
    report = check_reachability(problems.k1(knee_target_deg=10))
    report.reachable                       # False
    report.joint("knee_flexion").worst_margin

Along the reference sampled every ``resolution`` s over one period, at each sample and
for each free joint j (angles rad, rates rad/s, torques N m, + in the +q direction):

    tau_req = ID(q_ref, qd_ref, qdd_ref)_j - tau_passive(q_ref, qd_ref)_j - tau_seat_j

ID is the inverse dynamics of the whole five-joint leg with the locked joints held at
their angles (zero velocity and acceleration), so its free-joint part is
D_FF qdd_F + h_F, exactly what the model's ODE balances. The capacity is what the
stimulated groups of joint j that push in the direction of tau_req give at full
activation (a = 1, full fitness):

    C_j = sum_{k on j, sign_k = sign(tau_req)} s * T_max_fes,k * f_l,k(q_j) * f_v,k(qd_j)

with s the strength scale (default :data:`DEFAULT_STRENGTH_SCALE`, 0.8, the closed-loop
test's plant: every T_max 20 % lower; the nominal s = 1 is reported too). The margin is

    margin = 1 - |tau_req| / C_j

(1: nothing needed; 0: exactly at capacity; < 0: unreachable). A need with no
capacity in its direction (C_j = 0, e.g. no electrode on that side) has margin -inf.
A need below :data:`NEED_TOLERANCE` counts as none (margin 1).

The seat as a support
---------------------
docs/problems.md: seated, "the seat carries the thigh: hip flexors cannot hold a
thigh horizontal on their own", and L5's static check is made "with the seat as a
support". The model's seat is a stiff spring: holding the thigh a fraction of a
millimetre lower gives it any force it needs, but its force at the exact reference pose
is only the rest force it was placed for. So, with hip flexion free and the thigh on
the seat, the check treats the seat as a rigid, frictionless, push-only support:

* Rule: the seat supplies whatever hip flexion torque (+) the leg needs, as long as the
  seat force this takes is positive; the muscles need only the part the seat cannot
  give. A need for hip extension (pressing the thigh down, -) gets nothing from it.
* The force is shared equally by the contact points touching the seat plane
  (depth >= :data:`SEAT_CONTACT_DEPTH` at the reference pose), as where the plane is
  placed for the rest pose: F_i = tau_hip / sum_i lever_i, lever_i = d(height_i)/dq_hip
  (m/rad, > 0: hip flexion lifts the point). That force also acts on the other free hip
  joints through the points' Jacobians, tau_seat = sum_i grad_i' F_i, and is subtracted
  there too (with the thigh abducted, the seat's push has a lever about the rotation
  axis).
* If the reference drives the thigh into the seat (a contact point more than
  :data:`SEAT_PENETRATION_LIMIT` deeper than at the rest pose), no muscle can follow
  it: the report says so and the exercise is unreachable ("the thigh never goes into
  the seat", L5).

With hip flexion locked (K1) the seat term is the model's own seat torque at the
reference pose (it acts on the hip only, so on no free joint of K1); without a seat it
is zero.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from emsmpc.checks import positive
from emsmpc.errors import ConfigError
from emsmpc.models.leg import LegModel
from emsmpc.models.muscle import force_length, force_velocity
from emsmpc.models.subject import JOINT_NAMES
from emsmpc.ocp.problems import Problem

#: N m, a muscle need below this counts as none (margin 1 whatever the capacity).
NEED_TOLERANCE = 1e-6
#: m, a seat contact point supports the thigh when its depth at the reference pose is at
#: least this (0: touching the seat plane; at the rest pose the depth is about 1.5 mm).
SEAT_CONTACT_DEPTH = 0.0
#: m, a contact point deeper than its rest depth by more than this means the reference
#: drives the thigh into the seat (L5's -10 deg rotation with 20 deg abduction: 20 mm).
SEAT_PENETRATION_LIMIT = 5e-3

_HIP_FLEXION = "hip_flexion"

#: How the seat enters the check, by :attr:`ReachabilityReport.seat_rule`.
SEAT_RULES: Mapping[str, str] = {
    "support": "the seat is a rigid push-only support under the thigh: it supplies any hip "
    "flexion (+) torque needed while its force stays positive (its push also acts on the "
    "other hip joints)",
    "model": "the model's seat torque at the reference pose (hip flexion locked)",
    "none": "no seat",
}


def _frozen(arr: np.ndarray) -> np.ndarray:
    out = np.array(arr, dtype=float)
    out.flags.writeable = False
    return out


@dataclass(frozen=True)
class JointReachability:
    """One free joint's verdict, at its worst sample in the checked strength.

    Attributes:
        joint: joint name (e.g. "knee_flexion").
        groups: the stimulated groups acting on this joint.
        worst_margin: 1 - |tau_req| / capacity at the worst sample (dimensionless;
            < 0 unreachable, -inf: a need with no capacity in its direction).
        time: s, the time of the worst sample within the period.
        q: rad, the reference angle there (``q_deg`` in deg).
        pose: (n_q,) rad, the reference angles of all free joints there.
        qd: rad/s, the reference rate there.
        tau_required: N m, signed (+ in the +q direction), the muscles' need there.
        capacity: N m, >= 0, the capacity there in the direction of the need, at the
            checked strength scale.
        capacity_nominal: N m, the same at nominal strength (scale 1).
        worst_margin_nominal: the worst margin over the period at nominal strength
            (it may occur at another sample).
        reachable: worst_margin >= 0.
    """

    joint: str
    groups: tuple[str, ...]
    worst_margin: float
    time: float
    q: float
    pose: tuple[float, ...]
    qd: float
    tau_required: float
    capacity: float
    capacity_nominal: float
    worst_margin_nominal: float
    reachable: bool

    @property
    def q_deg(self) -> float:
        """deg, the reference angle at the worst sample."""
        return math.degrees(self.q)


@dataclass(frozen=True)
class ReachabilitySeries:
    """The check along the reference, for plotting (read-only arrays, n_t samples).

    Attributes:
        t: (n_t,) s.
        q, qd, qdd: (n_t, n_q) rad, rad/s, rad/s^2, the reference of the free joints.
        tau_dynamics: (n_t, n_q) N m, inverse dynamics of the reference (D qdd + C qd + g
            on the free joints, locked joints at rest).
        tau_passive: (n_t, n_q) N m, the passive joint moments along the reference.
        tau_required: (n_t, n_q) N m, the muscles' need (signed),
            tau_dynamics - tau_passive - seat_support.
        capacity: (n_t, n_q) N m, capacity in the need's direction, checked strength.
        capacity_nominal: (n_t, n_q) N m, the same at nominal strength.
        margin: (n_t, n_q), 1 - |tau_required| / capacity (checked strength).
        margin_nominal: (n_t, n_q), the same at nominal strength.
        seat_support: (n_t, n_q) N m, the torque the seat supplies (subtracted from the
            need; zero without a seat).
        seat_force: (n_t,) N, the seat's total normal force (>= 0).
        seat_penetration: (n_t,) m, the deepest contact point's depth beyond its rest
            depth (> 0: deeper than at rest; zero without a seat).
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    tau_dynamics: np.ndarray
    tau_passive: np.ndarray
    tau_required: np.ndarray
    capacity: np.ndarray
    capacity_nominal: np.ndarray
    margin: np.ndarray
    margin_nominal: np.ndarray
    seat_support: np.ndarray
    seat_force: np.ndarray
    seat_penetration: np.ndarray


@dataclass(frozen=True)
class ReachabilityReport:
    """The static reachability check of one problem (see the module docstring).

    Attributes:
        problem: the problem's name ("K1", "L5").
        description: the problem's one-line description.
        subject: the subject's name.
        joints: one :class:`JointReachability` per free joint, in chain order.
        strength_scale: the checked strength multiplier (0.8: the 20 %-weaker plant).
        resolution: s, the sampling step along the reference.
        duration: s, the checked length (one period of the reference).
        seat_rule: how the seat entered: "support" (rigid push-only support under the
            thigh), "model" (the model's seat torque at the reference pose) or "none".
        max_seat_penetration: m, the largest seat_penetration over the period.
        thigh_into_seat: the reference drives the thigh into the seat by more than
            :data:`SEAT_PENETRATION_LIMIT`.
        reachable: every joint reachable at the checked strength, and the thigh never
            driven into the seat.
        reachable_nominal: the same at nominal strength.
        series: the time series.
    """

    problem: str
    description: str
    subject: str
    joints: tuple[JointReachability, ...]
    strength_scale: float
    resolution: float
    duration: float
    seat_rule: str
    max_seat_penetration: float
    thigh_into_seat: bool
    reachable: bool
    reachable_nominal: bool
    series: ReachabilitySeries

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(j.joint for j in self.joints)

    def joint(self, name: str) -> JointReachability:
        """The verdict of the joint called ``name``; ConfigError if it is not free."""
        for j in self.joints:
            if j.joint == name:
                return j
        raise ConfigError(
            f"joint must be one of the checked (free) joints {list(self.joint_names)}, "
            f"got {name!r}"
        )

    def to_dict(self, *, series: bool = True) -> dict[str, Any]:
        """A JSON-ready dict (angles in deg and rad, torques N m, times s); an infinite
        margin becomes None. ``series=False`` leaves the time series out."""
        out: dict[str, Any] = {
            "problem": self.problem,
            "description": self.description,
            "subject": self.subject,
            "strength_scale": self.strength_scale,
            "resolution_s": self.resolution,
            "duration_s": self.duration,
            "seat_rule": self.seat_rule,
            "max_seat_penetration_m": self.max_seat_penetration,
            "thigh_into_seat": self.thigh_into_seat,
            "reachable": self.reachable,
            "reachable_nominal": self.reachable_nominal,
            "joints": [
                {
                    "joint": j.joint,
                    "groups": list(j.groups),
                    "worst_margin": _finite_or_none(j.worst_margin),
                    "worst_margin_nominal": _finite_or_none(j.worst_margin_nominal),
                    "time_s": j.time,
                    "q_rad": j.q,
                    "q_deg": j.q_deg,
                    "pose_deg": [math.degrees(v) for v in j.pose],
                    "qd_rad_s": j.qd,
                    "tau_required_Nm": j.tau_required,
                    "capacity_Nm": j.capacity,
                    "capacity_nominal_Nm": j.capacity_nominal,
                    "reachable": j.reachable,
                }
                for j in self.joints
            ],
        }
        if series:
            s = self.series
            out["series"] = {
                "t_s": s.t.tolist(),
                "joints": list(self.joint_names),
                "q_rad": s.q.tolist(),
                "tau_dynamics_Nm": s.tau_dynamics.tolist(),
                "tau_passive_Nm": s.tau_passive.tolist(),
                "tau_required_Nm": s.tau_required.tolist(),
                "capacity_Nm": s.capacity.tolist(),
                "capacity_nominal_Nm": s.capacity_nominal.tolist(),
                "margin": [[_finite_or_none(v) for v in row] for row in s.margin.tolist()],
                "seat_support_Nm": s.seat_support.tolist(),
                "seat_force_N": s.seat_force.tolist(),
                "seat_penetration_m": s.seat_penetration.tolist(),
            }
        return out


def _finite_or_none(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


#: The strength the check assumes by default: the closed-loop test's plant, every T_max
#: 20 % lower than the model's (reference problems, mismatch).
DEFAULT_STRENGTH_SCALE = 0.8


# ------------------------------------------------------------------------------ check


def check_reachability(
    problem: Problem,
    *,
    strength_scale: float | None = None,
    resolution: float | None = None,
) -> ReachabilityReport:
    """The static reachability check of ``problem``'s reference (module docstring).

    Args:
        problem: a reference problem (``problems.k1()``, ``problems.l5()``, ...).
        strength_scale: > 0, the muscles' strength multiplier to check against;
            default :data:`DEFAULT_STRENGTH_SCALE` (0.8, the test plant's).
            Nominal strength (1) is reported alongside.
        resolution: s, > 0, the sampling step along the reference; default
            ``problem.dt``. Samples run from 0 to one period inclusive.

    Returns:
        A :class:`ReachabilityReport`.

    Raises:
        ConfigError: a strength scale or resolution that is not a finite number > 0.
    """
    scale = positive(DEFAULT_STRENGTH_SCALE if strength_scale is None else strength_scale,
                     "strength_scale")
    step = positive(problem.dt if resolution is None else resolution, "resolution", "s")
    model = problem.model
    duration = _duration(problem)
    t = step * np.arange(math.floor(duration / step + 1e-9) + 1)  # 0 .. duration
    q, qd, qdd = (np.atleast_2d(np.asarray(v, dtype=float)) for v in problem.reference(t))

    terms = _terms_function(model)
    ev = terms.map(t.size)(q.T, qd.T, qdd.T)
    tau_id, tau_pas, tau_seat_model, depth, grad, cap_groups = (
        np.array(v, dtype=float) for v in ev
    )
    nq, n_pts = model.nq, _n_points(model)
    tau_id, tau_pas, tau_seat_model = tau_id.T, tau_pas.T, tau_seat_model.T  # (n_t, nq)
    depth = depth.T.reshape(t.size, n_pts)  # (n_t, n_pts)
    grad = grad.T.reshape(t.size, n_pts, nq) if n_pts else np.zeros((t.size, 0, nq))
    cap_groups = cap_groups.T.reshape(t.size, model.n_stim)

    tau_raw = tau_id - tau_pas
    seat_rule = _seat_rule(model)
    seat_support = np.zeros_like(tau_raw)
    seat_force = np.zeros(t.size)
    penetration = np.zeros(t.size)
    if seat_rule == "model":
        seat_support = tau_seat_model
    elif seat_rule == "support":
        seat_support, seat_force = _seat_support(model, tau_raw, depth, grad)
    if n_pts:
        penetration = np.max(depth - _rest_depth(model, terms), axis=1)
    tau_req = tau_raw - seat_support

    cap_nom = _capacity(model, tau_req, cap_groups)  # at scale 1
    cap = scale * cap_nom
    margin = _margin(tau_req, cap)
    margin_nom = _margin(tau_req, cap_nom)

    joints = []
    for j, name in enumerate(model.free_joints):
        k = int(np.argmin(margin[:, j]))
        groups = tuple(
            g for g in model.stimulated if JOINT_NAMES[model.muscles[g].joint] == name
        )
        joints.append(
            JointReachability(
                joint=name,
                groups=groups,
                worst_margin=float(margin[k, j]),
                time=float(t[k]),
                q=float(q[k, j]),
                pose=tuple(float(v) for v in q[k]),
                qd=float(qd[k, j]),
                tau_required=float(tau_req[k, j]),
                capacity=float(cap[k, j]),
                capacity_nominal=float(cap_nom[k, j]),
                worst_margin_nominal=float(np.min(margin_nom[:, j])),
                reachable=bool(margin[k, j] >= 0.0),
            )
        )
    max_pen = float(np.max(penetration)) if t.size else 0.0
    into_seat = bool(max_pen > SEAT_PENETRATION_LIMIT)
    series = ReachabilitySeries(
        t=_frozen(t), q=_frozen(q), qd=_frozen(qd), qdd=_frozen(qdd),
        tau_dynamics=_frozen(tau_id), tau_passive=_frozen(tau_pas),
        tau_required=_frozen(tau_req), capacity=_frozen(cap),
        capacity_nominal=_frozen(cap_nom), margin=_frozen(margin),
        margin_nominal=_frozen(margin_nom), seat_support=_frozen(seat_support),
        seat_force=_frozen(seat_force), seat_penetration=_frozen(penetration),
    )
    return ReachabilityReport(
        problem=problem.name,
        description=problem.description,
        subject=str(getattr(model.subject, "name", "")),
        joints=tuple(joints),
        strength_scale=scale,
        resolution=step,
        duration=duration,
        seat_rule=seat_rule,
        max_seat_penetration=max_pen,
        thigh_into_seat=into_seat,
        reachable=bool(all(j.reachable for j in joints) and not into_seat),
        reachable_nominal=bool(np.all(margin_nom >= 0.0) and not into_seat),
        series=series,
    )


# ---------------------------------------------------------------------------- helpers


def _duration(problem: Problem) -> float:
    """s, one period of the reference."""
    period = getattr(problem.reference, "period", None)
    if period is None or not (math.isfinite(period) and period > 0):
        raise ConfigError(f"{problem.name}'s reference has no finite period to check over, "
                          f"got {period!r}")
    return float(period)


def _n_points(model: LegModel) -> int:
    return len(model.seat.point_fractions) if model.seat is not None else 0


def _seat_rule(model: LegModel) -> str:
    if model.seat is None:
        return "none"
    return "support" if _HIP_FLEXION in model.free_joints else "model"


def _terms_function(model: LegModel) -> ca.Function:
    """Function (q_f, qd_f, qdd_f) -> (tau_id, tau_passive, tau_seat, depth, grad, cap).

    tau_* (n_q,) N m on the free joints; depth (n_pts,) m of each seat point; grad
    (n_pts * n_q,) m/rad, row-major d(height_i)/dq_f (= -d depth_i / dq_f); cap
    (n_stim,) N m, T_max_fes * f_l * f_v of each stimulated group at nominal strength.
    """
    nq = model.nq
    q_f, qd_f, qdd_f = (ca.SX.sym(s, nq) for s in ("q", "qd", "qdd"))
    sl = model.slices()
    x = ca.SX.zeros(model.nx)
    x[sl["q"]] = q_f
    x[sl["qd"]] = qd_f
    if "fit" in sl:
        x[sl["fit"]] = 1.0
    out = model.outputs(x=x, u=ca.SX.zeros(model.nu), p=ca.DM(model.p_nominal))
    q_full, qd_full = out["q_full"], out["qd_full"]
    _, qdd_full = model.full_q(ca.SX.zeros(nq), qdd_f)  # locked joints: zero acceleration
    free_idx = [JOINT_NAMES.index(j) for j in model.free_joints]
    tau_id = model.limb.inverse_dynamics(q_full, qd_full, qdd_full)[free_idx]
    depth = out["seat_depth"]
    if depth.numel() > 0:
        grad = -ca.jacobian(depth, q_f)  # (n_pts, nq)
        grad_flat = ca.reshape(grad.T, -1, 1)  # row-major
    else:
        grad_flat = ca.SX.zeros(0)
    caps = []
    for g in model.stimulated:
        prm = model.muscles[g]
        caps.append(prm.T_max_fes * force_length(q_full[prm.joint], prm)
                    * force_velocity(qd_full[prm.joint], prm))
    return ca.Function(
        "reachability_terms",
        [q_f, qd_f, qdd_f],
        [tau_id, out["tau_passive"], out["tau_seat"], depth, grad_flat, ca.vertcat(*caps)],
        ["q", "qd", "qdd"],
        ["tau_id", "tau_passive", "tau_seat", "seat_depth", "seat_grad", "capacity"],
    )


def _rest_depth(model: LegModel, terms: ca.Function) -> np.ndarray:
    """(n_pts,) m, each seat point's depth at the model's start pose, at rest."""
    free_idx = [JOINT_NAMES.index(j) for j in model.free_joints]
    q0 = model.start_pose[free_idx]
    z = np.zeros(model.nq)
    return np.array(terms(q0, z, z)[3], dtype=float).ravel()


def _seat_support(
    model: LegModel, tau_raw: np.ndarray, depth: np.ndarray, grad: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """((n_t, n_q) N m, (n_t,) N): the seat's torque and total force under the support
    rule (module docstring), from the need without the seat tau_raw (n_t, n_q), the
    points' depths (n_t, n_pts) m and height gradients (n_t, n_pts, n_q) m/rad."""
    hip = model.free_joints.index(_HIP_FLEXION)
    on = depth >= SEAT_CONTACT_DEPTH  # (n_t, n_pts)
    lever = np.sum(np.where(on, grad[:, :, hip], 0.0), axis=1)  # m/rad
    need = tau_raw[:, hip]
    ok = (need > 0.0) & (lever > 0.0)
    per_point = np.where(ok, need / np.where(lever > 0.0, lever, 1.0), 0.0)  # N
    support = per_point[:, None] * np.sum(np.where(on[:, :, None], grad, 0.0), axis=1)
    force = per_point * np.sum(on, axis=1)
    return support, force


def _capacity(model: LegModel, tau_req: np.ndarray, cap_groups: np.ndarray) -> np.ndarray:
    """(n_t, n_q) N m, nominal capacity of each joint in the direction of its need.

    A need within NEED_TOLERANCE has no direction; its capacity is the larger side's.
    """
    n_t = tau_req.shape[0]
    plus = np.zeros((n_t, model.nq))
    minus = np.zeros((n_t, model.nq))
    for k, g in enumerate(model.stimulated):
        prm = model.muscles[g]
        j = model.free_joints.index(JOINT_NAMES[prm.joint])
        target = plus if prm.sign > 0 else minus
        target[:, j] += cap_groups[:, k]
    return np.where(
        tau_req > NEED_TOLERANCE, plus,
        np.where(tau_req < -NEED_TOLERANCE, minus, np.maximum(plus, minus)),
    )


def _margin(tau_req: np.ndarray, cap: np.ndarray) -> np.ndarray:
    need = np.abs(tau_req)
    with np.errstate(divide="ignore", invalid="ignore"):
        m = 1.0 - need / cap
    m = np.where(cap > 0.0, m, -np.inf)
    return np.where(need <= NEED_TOLERANCE, 1.0, m)
