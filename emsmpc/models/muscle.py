"""Joint-level FES muscle groups: recruitment, activation, torque, fatigue, stimulator units.

Every function here returns a CasADi expression of its inputs (SX, MX, DM, or a plain
float / numpy array), with no Python branching on symbolic values: switches are
``fmin`` / ``fmax`` or smooth blends, so the same code builds SX Functions for the OCP
and evaluates numbers for the plant. Parameters are plain floats in
:class:`MuscleGroupParameters`. Each default names its source and how sure it is: [V]
read in the source itself, [T] read in a third-party transcription of it, [U] not
verified (a placeholder or an engineering choice inside a published range).

Groups and signs
----------------
Joints in q order (rad): hip_flexion (+ flexion), hip_abduction (+ abduction),
hip_rotation (+ internal), knee_flexion (+ flexion), ankle_dorsiflexion (+ dorsiflexion);
the hip's angles are ISB / OpenSim's (flexion, then abduction, then rotation), so each
group acts on the same anatomical motion in every posture.
A torque is positive in the +q direction. :data:`MUSCLE_GROUPS` lists ten groups, one
agonist/antagonist pair per joint, each with its joint index and ``sign`` (+1: the
group pushes +q). A group *shortens* when it moves its joint in its own direction,
i.e. when ``v = sign * qd > 0`` (concentric); ``v < 0`` is eccentric.

Equations (per group; u, r, a, fit dimensionless, angles rad, rates rad/s, s, N m)
--------------------------------------------------------------------------------
Recruitment, plant (Veltink et al. 1992, as in cocofest)::

    r_pw(u) = clip((u - u_thr) / (u_sat - u_thr), 0, 1)

Recruitment, NLP (smooth, monotone, non-zero slope everywhere, exact endpoints)::

    g(u) = sp(u - u_thr) - sp(u - u_sat),   sp(x) = log(1 + exp(k x)) / k,
    k    = recruitment_sharpness / (u_sat - u_thr)
    r(u) = (g(u) - g(0)) / (g(1) - g(0))     ->  r(0) = 0, r(1) = 1 exactly

First-order activation (docs/problems.md)::

    da/dt = (r - a) / tau(r, a),
    tau   = tau_deact + (tau_act - tau_deact) * sigmoid(k_tau (r - a)),  k_tau = 50

With k_tau = 50 the blend is within 1e-8 of tau_act (tau_deact) while |r - a| > 0.37,
i.e. over the whole first time constant of a unit step; it only moves toward the mean
of the two as a -> r, where the rate (r - a)/tau vanishes anyway.

Joint torque (Anderson, Madigan & Nussbaum 2007, Table 3, via RBDL's transcription)::

    tau_k = sign * a * fit * T_max_able * fes_fraction * f_l(q) * f_v(sign * qd)
    f_l(q) = max(cos(min(|c2 (q - c3)|, pi/2)), fl_floor)
    f_v(v) = max((1 - w) / (1 + w / k_fv), 0)            v >= 0 (concentric), w = v/omega_max
           = 1 + (E - 1) tanh(s |w|),  s = (1 + 1/k_fv)/(E - 1)   v < 0 (eccentric)

Anderson's concentric hyperbola (2c4c5 + w(c5 - 3c4)) / (2c4c5 + w(2c5 - 4c4)) is exactly
(1 - v/omega_max) / (1 + v/omega_d) with omega_max = 2c4c5/(3c4 - c5) and
omega_d = 2c4c5/(2c5 - 4c4); :func:`anderson_velocity_shape` returns
(omega_max, k_fv = omega_d / omega_max). The eccentric branch (Anderson's c6 branch is
not verified) is a bounded smooth rise to E = ``fv_ecc_max`` (default 1.4, inside the
1.3-1.5 x isometric usually quoted for lengthening muscle) whose slope at v = 0 matches
the concentric one, so f_v is C1 with f_v(0) = 1. The cosine argument is capped at
pi/2 so f_l never rises again past the first zero, and floored at ``fl_floor`` (0.05)
so it is never negative.

Angle mapping to Anderson (uncertain): Anderson's angles are inferred (not stated in
the transcriptions, so unverified) to be hip flexion +, knee flexion + (0 = straight knee) and
ankle dorsiflexion + (0 = foot perpendicular to the shank), each 0 at anatomical
neutral. These coincide with our q for hip_flexion, knee_flexion and
ankle_dorsiflexion, so theta = q with no offset or sign flip. The c3 values are
consistent with this (knee extensors peak at 65 deg flexion, hip extensors at 53 deg
flexion, plantarflexors at 23 deg dorsiflexion), but a neutral-offset mismatch of
~10 deg cannot be excluded. Anderson's omega is positive when the group shortens,
which is our v = sign * qd.

Non-sagittal groups (hip rotators, ab/adductors) have no Anderson data: f_l = 1
(c2 = 0) and a Hill hyperbola with k_fv = 0.25 (a typical Hill curvature) and
omega_max = 8 rad/s (placeholder between Anderson's hip extension 6.5 and hip flexion
8.9 rad/s). Anderson's ankle plantarflexion coefficients give 3c4 < c5, a hyperbola that
never reaches zero; that group uses omega_max = |2c4c5/(c5 - 3c4)| = 11.8 rad/s (the
value RBDL reports) with k_fv = 0.25.

Fatigue (Riener, Quintern & Schmidt 1996; Riener & Fuhr 1998; cocofest defaults)::

    dfit/dt = (fit_min - fit) a lam / T_fat + (1 - fit)(1 - a lam) / T_rec,
    lam(f)  = 1 - beta + beta (f / 100)^2,  beta = 0.6      (f in Hz; default lam = 1)

Stimulator units
----------------
:class:`DeviceProfile` (default Hasomed RehaStim2 via pyScienceMode: 0-130 mA, 0-500 us,
at most 50 Hz) maps u in [0, 1] to a (current mA, pulse width us) pair:

* ``mode="current"`` (default): current = u * current_ma, pulse width fixed at
  ``pulse_width_us`` (default 300 us, the clinical setting of cocofest's cycling
  example). The recruitment defaults u_thr = 20/130, u_sat = 60/130 are the cocofest
  Veltink 20 / 60 mA current threshold / saturation on this 0-130 mA scale, so they
  assume this mode.
* ``mode="pulse_width"``: pulse width = u * pulse_width_us at fixed current_ma.

The charge per phase is Q = I PW (1 mA x 1 us = 1 nC): 130 mA x 300 us = 39 uC at u = 1
for the default profile; 130 mA x 500 us = 65 uC at the RehaStim2 limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, NamedTuple

import casadi as ca
import numpy as np

from emsmpc.checks import is_real, positive
from emsmpc.errors import ConfigError, SubjectError

Expr = Any  # float, numpy array, ca.SX, ca.MX or ca.DM


class MuscleGroup(NamedTuple):
    """A lumped muscle group acting on one joint.

    Attributes:
        name: group name, e.g. ``"knee_extensors"``.
        joint: index into q (0 hip_flexion, 1 hip_abduction, 2 hip_rotation, 3 knee_flexion,
            4 ankle_dorsiflexion).
        sign: +1 if the group's torque pushes +q, -1 if it pushes -q.
    """

    name: str
    joint: int
    sign: int


#: The ten groups, in this (control-vector) order: per joint in q order, the group
#: pushing +q first, then its antagonist.
MUSCLE_GROUPS: tuple[MuscleGroup, ...] = (
    MuscleGroup("hip_flexors", 0, +1),
    MuscleGroup("hip_extensors", 0, -1),
    MuscleGroup("hip_abductors", 1, +1),
    MuscleGroup("hip_adductors", 1, -1),
    MuscleGroup("hip_internal_rotators", 2, +1),
    MuscleGroup("hip_external_rotators", 2, -1),
    MuscleGroup("knee_flexors", 3, +1),
    MuscleGroup("knee_extensors", 3, -1),
    MuscleGroup("ankle_dorsiflexors", 4, +1),
    MuscleGroup("ankle_plantarflexors", 4, -1),
)

MUSCLE_GROUP_NAMES: tuple[str, ...] = tuple(g.name for g in MUSCLE_GROUPS)
_BY_NAME = {g.name: g for g in MUSCLE_GROUPS}


def antagonist_pairs(group_names: tuple[str, ...] | list[str]) -> list[tuple[int, int, int]]:
    """The agonist/antagonist pairs of :data:`MUSCLE_GROUPS` whose two groups are both in
    ``group_names``: (joint index, index of the group pushing +q, index of the group
    pushing -q), indices into ``group_names``, in joint order."""
    names = list(group_names)
    out = []
    for j in sorted({g.joint for g in MUSCLE_GROUPS}):
        plus = [g.name for g in MUSCLE_GROUPS if g.joint == j and g.sign > 0]
        minus = [g.name for g in MUSCLE_GROUPS if g.joint == j and g.sign < 0]
        out += [(j, names.index(a), names.index(b))
                for a in plus for b in minus if a in names and b in names]
    return out


def muscle_group(name: str) -> MuscleGroup:
    """The :class:`MuscleGroup` called ``name``; ConfigError for an unknown name."""
    try:
        return _BY_NAME[name]
    except KeyError:
        raise ConfigError(
            f"muscle group must be one of {list(MUSCLE_GROUP_NAMES)}, got {name!r}"
        ) from None


def anderson_velocity_shape(c4: float, c5: float) -> tuple[float, float]:
    """(omega_max rad/s, k_fv) of Anderson's concentric hyperbola (see module docstring).

    Raises ConfigError if the hyperbola does not fall to zero at a finite positive
    velocity (3 c4 <= c5) or has a pole at positive velocity (2 c5 <= 4 c4).
    """
    if not (c4 > 0 and c5 > 0):
        raise ConfigError(f"Anderson c4, c5 must be > 0, got c4={c4!r}, c5={c5!r}")
    if not 3 * c4 > c5:
        raise ConfigError(
            f"Anderson hyperbola needs 3*c4 > c5 to reach zero, got c4={c4!r}, c5={c5!r}"
        )
    if not 2 * c5 > 4 * c4:
        raise ConfigError(
            f"Anderson hyperbola needs 2*c5 > 4*c4 (no pole), got c4={c4!r}, c5={c5!r}"
        )
    omega_max = 2 * c4 * c5 / (3 * c4 - c5)
    omega_d = 2 * c4 * c5 / (2 * c5 - 4 * c4)
    return omega_max, omega_d / omega_max


@dataclass(frozen=True)
class MuscleGroupParameters:
    """Parameters of one muscle group (all floats; see the module docstring).

    Attributes:
        name: one of :data:`MUSCLE_GROUP_NAMES` (sets ``joint`` and ``sign``).
        T_max_able: N m, > 0, able-bodied maximal isometric torque at the optimal angle.
        fes_fraction: in (0, 1], share of T_max_able reachable by stimulation.
        u_thr: in [0, 1), normalised intensity at which recruitment starts.
        u_sat: in (u_thr, 1], normalised intensity at which recruitment saturates.
        recruitment_sharpness: > 0, softplus sharpness of the smooth recruitment, per
            ramp width (u_sat - u_thr).
        tau_act: s, > 0, activation time constant (r > a).
        tau_deact: s, > 0, deactivation time constant (r < a).
        tau_switch_sharpness: > 0, 1/(unit of r - a), sigmoid blend of the two.
        c2: 1/rad, >= 0, Anderson torque-angle width (0: f_l = 1).
        c3: rad, Anderson optimal angle, in our q convention.
        c4, c5: rad/s, Anderson velocity coefficients (None: not from Anderson).
        omega_max: rad/s, > 0, shortening velocity at which f_v = 0 (None: from c4, c5).
        fv_curvature: > 0, Hill curvature k_fv (None: from c4, c5).
        fv_ecc_max: in [1, 2], eccentric plateau of f_v.
        fl_floor: in (0, 1), lower bound of f_l.
        T_fat: s, > 0, Riener fatigue time constant.
        T_rec: s, > 0, Riener recovery time constant.
        fit_min: in [0, 1), fitness floor under sustained stimulation.
    """

    name: str
    T_max_able: float
    fes_fraction: float = 0.45
    u_thr: float = 20.0 / 130.0
    u_sat: float = 60.0 / 130.0
    recruitment_sharpness: float = 10.0
    tau_act: float = 0.10
    tau_deact: float = 0.15
    tau_switch_sharpness: float = 50.0
    c2: float = 0.0
    c3: float = 0.0
    c4: float | None = None
    c5: float | None = None
    omega_max: float | None = None
    fv_curvature: float | None = None
    fv_ecc_max: float = 1.4
    fl_floor: float = 0.05
    T_fat: float = 30.0
    T_rec: float = 50.0
    fit_min: float = 0.2

    def __post_init__(self) -> None:
        if self.name not in _BY_NAME:
            raise ConfigError(
                f"muscle group name must be one of {list(MUSCLE_GROUP_NAMES)}, got {self.name!r}"
            )
        for f in fields(self):
            val = getattr(self, f.name)
            if f.name == "name" or val is None:
                continue
            if not (is_real(val) and math.isfinite(val)):
                self._fail(f.name, val, "a finite number")
        if (self.c4 is None) != (self.c5 is None):
            self._fail("c4", self.c4, "given together with c5")
        if self.c4 is not None and (self.omega_max is None or self.fv_curvature is None):
            try:
                w_max, k_fv = anderson_velocity_shape(self.c4, self.c5)
            except ConfigError as exc:
                raise ConfigError(
                    f"muscle group {self.name!r}: {exc}; give omega_max and fv_curvature"
                ) from None
            if self.omega_max is None:
                object.__setattr__(self, "omega_max", w_max)
            if self.fv_curvature is None:
                object.__setattr__(self, "fv_curvature", k_fv)
        if self.omega_max is None:
            object.__setattr__(self, "omega_max", 8.0)
        if self.fv_curvature is None:
            object.__setattr__(self, "fv_curvature", 0.25)

        positive = (
            "T_max_able", "recruitment_sharpness", "tau_act", "tau_deact",
            "tau_switch_sharpness", "omega_max", "fv_curvature", "T_fat", "T_rec",
        )
        for fname in positive:
            if not getattr(self, fname) > 0:
                self._fail(fname, getattr(self, fname), "> 0")
        if not 0 < self.fes_fraction <= 1:
            self._fail("fes_fraction", self.fes_fraction, "in (0, 1]")
        if not 0 <= self.u_thr < 1:
            self._fail("u_thr", self.u_thr, "in [0, 1)")
        if not self.u_thr < self.u_sat <= 1:
            self._fail("u_sat", self.u_sat, f"in (u_thr={self.u_thr!r}, 1]")
        if not self.c2 >= 0:
            self._fail("c2", self.c2, ">= 0")
        for fname in ("c4", "c5"):
            val = getattr(self, fname)
            if val is not None and not val > 0:
                self._fail(fname, val, "> 0")
        if not 1 <= self.fv_ecc_max <= 2:
            self._fail("fv_ecc_max", self.fv_ecc_max, "in [1, 2]")
        if not 0 < self.fl_floor < 1:
            self._fail("fl_floor", self.fl_floor, "in (0, 1)")
        if not 0 <= self.fit_min < 1:
            self._fail("fit_min", self.fit_min, "in [0, 1)")

    def _fail(self, field: str, value: object, allowed: str) -> None:
        raise ConfigError(f"muscle group {self.name!r}: {field} must be {allowed}, got {value!r}")

    @property
    def joint(self) -> int:
        """Index into q of the joint this group acts on."""
        return _BY_NAME[self.name].joint

    @property
    def sign(self) -> int:
        """+1 if the group pushes +q, -1 if it pushes -q."""
        return _BY_NAME[self.name].sign

    @property
    def T_max_fes(self) -> float:
        """N m, the stimulated maximum T_max_able * fes_fraction."""
        return self.T_max_able * self.fes_fraction


def default_muscle_parameters(
    body_mass: float = 75.0, height: float = 1.75
) -> dict[str, MuscleGroupParameters]:
    """Default parameters of every group, keyed by name in :data:`MUSCLE_GROUPS` order.

    Args:
        body_mass: kg, > 0, the subject's body mass.
        height: m, > 0, the subject's stature.

    The T_max_able numbers written below are for the 75 kg, 1.75 m male reference
    subject. Anderson et al. (2007) normalise torque by body mass x height x g, so every
    group's T_max_able is multiplied by (body_mass * height) / (75 kg * 1.75 m); the
    default arguments give the factor 1.0 and reproduce the written numbers exactly. The
    placeholder groups (hip rotators, ab/adductors) are scaled the same way. No other
    parameter depends on body size. Raises SubjectError unless body_mass and height are
    finite numbers > 0.

    Shared by every group: fes_fraction 0.45 (Riener & Fuhr-style transcription
    nag92/LegMuscleModel [T/U]); u_thr 20/130, u_sat 60/130 (cocofest
    Veltink 20/60 mA on the RehaStim2 0-130 mA scale [T]); tau_act 0.10 s, tau_deact
    0.15 s (engineering default inside the FES range 0.03-0.26 s [U]);
    T_fat 30 s, T_rec 50 s, fit_min 0.2 (cocofest Riener/Veltink defaults [T]).
    """
    body_mass = positive(body_mass, "body_mass", "kg", error=SubjectError)
    height = positive(height, "height", "m", error=SubjectError)
    scale = (body_mass * height) / (75.0 * 1.75)  # 1.0 exactly for the reference subject
    P = MuscleGroupParameters
    groups = [
        # Sagittal groups: Anderson et al. 2007 Table 3, young males, T_max = c1 * 1.75 m *
        # 75 kg * g (RBDL Millard2016TorqueMuscle transcription [T]).
        P("hip_flexors", T_max_able=146.0 * scale, c2=0.738, c3=-0.214, c4=2.095, c5=4.267),
        P("hip_extensors", T_max_able=207.0 * scale, c2=0.958, c3=0.932, c4=1.578, c5=3.190),
        # Hip ab/adduction: no retrievable source, 100 N m placeholder [U].
        P("hip_abductors", T_max_able=100.0 * scale),
        P("hip_adductors", T_max_able=100.0 * scale),
        # Hip rotation: no retrievable source, 40 N m placeholder [U].
        P("hip_internal_rotators", T_max_able=40.0 * scale),
        P("hip_external_rotators", T_max_able=40.0 * scale),
        P("knee_flexors", T_max_able=112.0 * scale, c2=0.869, c3=0.522, c4=2.008, c5=5.233),
        P("knee_extensors", T_max_able=210.0 * scale, c2=1.258, c3=1.133, c4=1.517, c5=3.952),
        P("ankle_dorsiflexors", T_max_able=42.5 * scale, c2=1.510, c3=-0.187, c4=0.699, c5=1.940),
        # Anderson's plantarflexor c4, c5 give 3*c4 < c5 (no zero crossing): omega_max is
        # |2c4c5/(c5 - 3c4)| = 11.8 rad/s as RBDL reports it, Hill curvature 0.25 [U].
        P("ankle_plantarflexors", T_max_able=122.0 * scale, c2=1.391, c3=0.408, c4=0.987, c5=3.558,
          omega_max=abs(2 * 0.987 * 3.558 / (3.558 - 3 * 0.987)), fv_curvature=0.25),
    ]
    return {p.name: p for p in groups}


# ---------------------------------------------------------------------------- helpers


def _symbolic(x: Expr) -> bool:
    """Whether x is a CasADi matrix (else numpy/float: numpy's own functions, which are
    ~50 times faster on arrays than CasADi's operators, which convert to DM)."""
    return isinstance(x, ca.SX | ca.MX | ca.DM)


def _clip01(x: Expr) -> Expr:
    if not _symbolic(x):
        # np.fmin/fmax as CasADi's: a NaN gives way to the bound (NaN -> 0).
        return np.fmin(np.fmax(x, 0.0), 1.0)
    return ca.fmin(ca.fmax(x, 0.0), 1.0)


def _softplus(x: Expr, k: float) -> Expr:
    """log(1 + exp(k x)) / k, written so exp never overflows."""
    z = k * x
    if not _symbolic(z):
        return (np.fmax(z, 0.0) + np.log1p(np.exp(-np.abs(z)))) / k
    return (ca.fmax(z, 0.0) + ca.log1p(ca.exp(-ca.fabs(z)))) / k


def _sigmoid(x: Expr) -> Expr:
    return 0.5 * (1.0 + ca.tanh(0.5 * x))


# ------------------------------------------------------------------------ recruitment


def recruitment_piecewise(u: Expr, p: MuscleGroupParameters) -> Expr:
    """Veltink 1992 piecewise-linear recruitment clip((u - u_thr)/(u_sat - u_thr), 0, 1)."""
    return _clip01((u - p.u_thr) / (p.u_sat - p.u_thr))


def recruitment_smooth(u: Expr, p: MuscleGroupParameters) -> Expr:
    """Normalised softplus ramp: smooth, strictly increasing, r(0) = 0 and r(1) = 1 exactly."""
    k = p.recruitment_sharpness / (p.u_sat - p.u_thr)

    def g(x: Expr) -> Expr:
        return _softplus(x - p.u_thr, k) - _softplus(x - p.u_sat, k)

    g0, g1 = g(0.0), g(1.0)
    return (g(u) - g0) / (g1 - g0)


def recruitment_inverse_table(
    p: MuscleGroupParameters, samples: int = 4001
) -> tuple[np.ndarray, np.ndarray]:
    """(r, u) on ``samples`` points: the smooth recruitment curve tabulated over u in
    [0, 1], strictly increasing in both, for :func:`stimulation_for_recruitment`."""
    grid = np.linspace(0.0, 1.0, samples)
    return np.asarray(recruitment_smooth(grid, p), dtype=float).ravel(), grid


def stimulation_for_recruitment(
    r: np.ndarray, p: MuscleGroupParameters, table: tuple[np.ndarray, np.ndarray] | None = None
) -> np.ndarray:
    """The intensity u in [0, 1] whose smooth recruitment is r (numpy, any shape).

    The inverse of :func:`recruitment_smooth` (strictly increasing, r(0) = 0, r(1) = 1),
    by monotone interpolation in ``table`` (default :func:`recruitment_inverse_table`,
    pass it in to reuse it); r outside [0, 1] (or NaN) is clipped (NaN as 0). On the
    default table the error in u is below 1e-4, far finer than a stimulator's
    1 mA / 130 mA step."""
    curve, grid = recruitment_inverse_table(p) if table is None else table
    r = np.clip(np.nan_to_num(np.asarray(r, dtype=float), nan=0.0), 0.0, 1.0)
    return np.interp(r, curve, grid)


# ------------------------------------------------------------------------- activation


def activation_time_constant(a: Expr, r: Expr, p: MuscleGroupParameters) -> Expr:
    """s, tau(r, a): tau_act when r > a, tau_deact when r < a, sigmoid blend between."""
    w = _sigmoid(p.tau_switch_sharpness * (r - a))
    return p.tau_deact + (p.tau_act - p.tau_deact) * w


def activation_rate(a: Expr, r: Expr, p: MuscleGroupParameters) -> Expr:
    """1/s, da/dt = (r - a) / tau(r, a)."""
    return (r - a) / activation_time_constant(a, r, p)


# ----------------------------------------------------------------------------- torque


def force_length(q_joint: Expr, p: MuscleGroupParameters) -> Expr:
    """Anderson torque-angle factor max(cos(min(|c2 (q - c3)|, pi/2)), fl_floor)."""
    arg = ca.fmin(ca.fabs(p.c2 * (q_joint - p.c3)), 0.5 * math.pi)
    return ca.fmax(ca.cos(arg), p.fl_floor)


def force_velocity(qd_joint: Expr, p: MuscleGroupParameters) -> Expr:
    """Torque-velocity factor f_v(sign * qd): 1 at rest, 0 at omega_max, <= fv_ecc_max."""
    w = p.sign * qd_joint / p.omega_max
    wc = ca.fmax(w, 0.0)  # shortening part
    we = ca.fmax(-w, 0.0)  # lengthening part
    k = p.fv_curvature
    concentric = ca.fmax((1.0 - wc) / (1.0 + wc / k), 0.0)
    e = p.fv_ecc_max - 1.0
    if e > 0:  # float parameter, not symbolic
        eccentric = e * ca.tanh((1.0 + 1.0 / k) / e * we)
    else:
        eccentric = 0.0 * we
    return concentric + eccentric  # each branch is 1 (resp. 0) when the other is active


def muscle_torque(
    a: Expr, q_joint: Expr, qd_joint: Expr, p: MuscleGroupParameters, fitness: Expr = 1.0
) -> Expr:
    """N m, sign * a * fitness * T_max_able * fes_fraction * f_l(q) * f_v(qd)."""
    return (
        p.sign * a * fitness * p.T_max_fes
        * force_length(q_joint, p) * force_velocity(qd_joint, p)
    )


# ---------------------------------------------------------------------------- fatigue


def frequency_factor(frequency_hz: Expr, beta: float = 0.6) -> Expr:
    """Riener's lambda(f) = 1 - beta + beta (f/100)^2 (0.42, 0.45, 0.55 at 20, 30, 50 Hz)."""
    if not 0 <= beta <= 1:
        raise ConfigError(f"frequency factor beta must be in [0, 1], got {beta!r}")
    return 1.0 - beta + beta * (frequency_hz / 100.0) ** 2


def fitness_rate(fit: Expr, a: Expr, p: MuscleGroupParameters, lam: Expr = 1.0) -> Expr:
    """1/s, Riener: (fit_min - fit) a lam / T_fat + (1 - fit)(1 - a lam) / T_rec."""
    return (p.fit_min - fit) * a * lam / p.T_fat + (1.0 - fit) * (1.0 - a * lam) / p.T_rec


# -------------------------------------------------------------------------- stimulator

STIMULATION_MODES = ("current", "pulse_width")


@dataclass(frozen=True)
class DeviceProfile:
    """A stimulator's limits and how u in [0, 1] maps to its units.

    Defaults: Hasomed RehaStim2 as pyScienceMode implements it [T]:
    0-130 mA, 0-500 us, at most 50 Hz; 30 Hz and 300 us are cocofest's clinical
    cycling settings [T].

    Attributes:
        name: label.
        max_current_ma, max_pulse_width_us, max_frequency_hz: device limits, > 0.
        mode: ``"current"`` (u scales current_ma at fixed pulse_width_us) or
            ``"pulse_width"`` (u scales pulse_width_us at fixed current_ma).
        current_ma: in (0, max_current_ma]; the current at u = 1 (or the fixed one).
        pulse_width_us: in (0, max_pulse_width_us]; the fixed (or u = 1) pulse width.
        frequency_hz: in (0, max_frequency_hz], the stimulation frequency.
    """

    name: str = "RehaStim2"
    max_current_ma: float = 130.0
    max_pulse_width_us: float = 500.0
    max_frequency_hz: float = 50.0
    mode: str = "current"
    current_ma: float = 130.0
    pulse_width_us: float = 300.0
    frequency_hz: float = 30.0

    def __post_init__(self) -> None:
        for fname in ("max_current_ma", "max_pulse_width_us", "max_frequency_hz"):
            val = getattr(self, fname)
            if not (is_real(val) and math.isfinite(val) and val > 0):
                self._fail(fname, val, "a finite number > 0")
        if self.mode not in STIMULATION_MODES:
            self._fail("mode", self.mode, f"one of {list(STIMULATION_MODES)}")
        for fname, limit in (
            ("current_ma", "max_current_ma"),
            ("pulse_width_us", "max_pulse_width_us"),
            ("frequency_hz", "max_frequency_hz"),
        ):
            val, top = getattr(self, fname), getattr(self, limit)
            if not (isinstance(val, (int, float)) and 0 < val <= top):
                self._fail(fname, val, f"in (0, {limit}={top!r}]")

    def _fail(self, field: str, value: object, allowed: str) -> None:
        raise ConfigError(f"device {self.name!r}: {field} must be {allowed}, got {value!r}")


def stimulus(u: Expr, profile: DeviceProfile) -> tuple[Expr, Expr]:
    """(current mA, pulse width us) for intensity u (clipped to [0, 1])."""
    uc = _clip01(u)
    if profile.mode == "current":  # a configuration string, not symbolic
        return uc * profile.current_ma, profile.pulse_width_us + 0.0 * uc
    return profile.current_ma + 0.0 * uc, uc * profile.pulse_width_us


def charge_per_phase_uC(u: Expr, profile: DeviceProfile) -> Expr:
    """uC, charge of one phase I * PW (1 mA x 1 us = 1 nC = 1e-3 uC)."""
    current, width = stimulus(u, profile)
    return current * width * 1e-3
