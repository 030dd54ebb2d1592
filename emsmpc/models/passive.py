"""Passive joint moments of the 5-DoF leg: elastic double exponentials plus viscous damping.

Joint order and signs are those of the model's q (rad), torques positive in the +q
direction:

    q1 hip_flexion (+ flexion), q2 hip_abduction (+ abduction), q3 hip_rotation
    (+ internal), q4 knee_flexion (+ flexion), q5 ankle_dorsiflexion (+ dorsiflexion),

the hip's three in the ISB / OpenSim sequence (flexion, then abduction, then rotation),
so they mean the same anatomical motion in every posture and the published moments,
written for these anatomical angles, apply in every posture.

Sagittal joints: Riener & Edrich 1999 (J Biomech 32:539-544)
----------------------------------------------------------------
Angles phi in DEGREES, moments M in N m, "the moment is positive in the + angle
direction". phi_H is hip flexion +, phi_K knee flexion +, and phi_A is
PLANTARFLEXION + in the paper:

    M_hip   = exp(1.4655 - 0.0034 phi_K - 0.0750 phi_H)
            - exp(1.3403 - 0.0226 phi_K + 0.0305 phi_H) + 8.072
    M_knee  = exp(1.800 - 0.0460 phi_A - 0.0352 phi_K + 0.0217 phi_H)
            - exp(-3.971 - 0.0004 phi_A + 0.0495 phi_K - 0.0128 phi_H)
            - 4.820 + exp(2.220 - 0.150 phi_K)
    M_ankle = exp(2.1016 - 0.0843 phi_A - 0.0176 phi_K)
            - exp(-7.9763 + 0.1949 phi_A + 0.0008 phi_K) - 1.792

(The knee's last term is exp(2.220 - 0.150 phi_K); one transcription prints 1.50.)

Conversion to our q:

* phi_H = deg(q1), phi_K = deg(q4): same sense as ours, so tau1 = M_hip and
  tau4 = M_knee unchanged.
* phi_A = -deg(q5), in both M_knee and M_ankle, because the paper's ankle angle is
  plantarflexion positive and ours is dorsiflexion positive.
* M_ankle is positive in the +phi_A (plantarflexion) direction, which is the -q5
  direction, so tau5 = -M_ankle. Check: at 20 deg dorsiflexion (phi_A = -20) the
  paper gives M_ankle = +42 N m (the stretched calf pushes toward plantarflexion),
  so tau5 = -42 N m, i.e. back toward plantarflexion in our convention.

Hip ab/adduction and rotation: Anderson 1999 limit moments
-----------------------------------------------------------
Anderson's thesis (Table G.2), as used in Falisse's 3dpredictsim
(``PassiveMoments/PassiveMomentsData.m``), q and theta in rad, OpenSim conventions:

    T(q) = k1 exp(k2 (q - theta2)) + k3 exp(k4 (q - theta1)),   theta1 < theta2

* Hip rotation: OpenSim hip_rotation is + internal like ours: tau3 = T_rot(q3).
* Hip adduction: OpenSim hip_adduction is + ADDUCTION, ours is + abduction, so
  q_opensim = -q2 and the torque, positive toward adduction, is flipped back:
  tau2 = -T_add(-q2). (With these symmetric coefficients this equals T_add(q2).)

Mid-range stiffness (ours, [U]): tau3 -= k_rot q3, tau2 -= k_abd q2, k = 5 N m/rad.
Anderson's moments are limit moments, practically zero mid-range (slope 5e-4 N m/rad
at 0), and the seat is frictionless. Relaxed tissue and seat friction, which the model
omits, hold a real leg; 5 N m/rad (0.09 N m/deg, small next to any stimulated torque)
stands in for them. Measured seated at rest, (abduction, rotation) stiffness block:
[[0, 0], [0, -10.6]] N m/rad without it (the hanging shank holds the rotation;
abduction, about the vertical across the frictionless seat, is neutral), [[-5, 0],
[0, -15.6]] with it; the linearised leg is stable either way (largest real eigenvalue
-0.035 1/s). (With the paper's hip order it was a saddle without it: [[-10.2, 2.4],
[2.4, 0]], an eigenvalue of +0.52 1/s.) Set both to 0 for the pure Anderson model.

Damping
-------
tau_damp = -d * qd per joint, d = 0.1 N m s/rad (KULeuvenNeuromechanics PredSim,
``createCasadi_PassTorq``).

Everything is a pure CasADi expression (no branching on values), so
:func:`passive_torque` accepts SX, MX, DM or numpy input and can sit inside an SX
Function; numpy/list input returns a DM.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import casadi as ca
import numpy as np

from emsmpc.checks import is_real
from emsmpc.errors import ConfigError

N_JOINTS = 5
_DEG = 180.0 / math.pi

# Field-name scheme for Riener & Edrich: <joint>_p* are the coefficients of the
# exponential that is ADDED, <joint>_n* of the one that is SUBTRACTED; the suffix
# names the angle the coefficient multiplies (0 = constant in the exponent).


@dataclass(frozen=True)
class PassiveParameters:
    """Every coefficient of the passive-moment model (see the module docstring).

    Riener & Edrich coefficients act on angles in deg and give N m; Anderson
    coefficients act on rad and give N m; ``damping`` is N m s/rad, one per joint
    in q order (a single number is broadcast to all five joints).
    """

    # --- Riener & Edrich 1999, M_hip (phi_K, phi_H) ---
    hip_p0: float = 1.4655  # R&E 1999 hip, exp #1 constant
    hip_p_knee: float = -0.0034  # R&E 1999 hip, exp #1 * phi_K
    hip_p_hip: float = -0.0750  # R&E 1999 hip, exp #1 * phi_H
    hip_n0: float = 1.3403  # R&E 1999 hip, exp #2 constant
    hip_n_knee: float = -0.0226  # R&E 1999 hip, exp #2 * phi_K
    hip_n_hip: float = 0.0305  # R&E 1999 hip, exp #2 * phi_H
    hip_offset: float = 8.072  # R&E 1999 hip, additive constant, N m
    # --- Riener & Edrich 1999, M_knee (phi_A, phi_K, phi_H) ---
    knee_p0: float = 1.800  # R&E 1999 knee, exp #1 constant
    knee_p_ankle: float = -0.0460  # R&E 1999 knee, exp #1 * phi_A (plantarflexion +)
    knee_p_knee: float = -0.0352  # R&E 1999 knee, exp #1 * phi_K
    knee_p_hip: float = 0.0217  # R&E 1999 knee, exp #1 * phi_H
    knee_n0: float = -3.971  # R&E 1999 knee, exp #2 constant
    knee_n_ankle: float = -0.0004  # R&E 1999 knee, exp #2 * phi_A (plantarflexion +)
    knee_n_knee: float = 0.0495  # R&E 1999 knee, exp #2 * phi_K
    knee_n_hip: float = -0.0128  # R&E 1999 knee, exp #2 * phi_H
    knee_offset: float = -4.820  # R&E 1999 knee, additive constant, N m
    knee_x0: float = 2.220  # R&E 1999 knee, extension-limit exp constant
    knee_x_knee: float = -0.150  # R&E 1999 knee, extension-limit exp * phi_K (not -1.50)
    # --- Riener & Edrich 1999, M_ankle (phi_A, phi_K) ---
    ankle_p0: float = 2.1016  # R&E 1999 ankle, exp #1 constant
    ankle_p_ankle: float = -0.0843  # R&E 1999 ankle, exp #1 * phi_A (plantarflexion +)
    ankle_p_knee: float = -0.0176  # R&E 1999 ankle, exp #1 * phi_K
    ankle_n0: float = -7.9763  # R&E 1999 ankle, exp #2 constant
    ankle_n_ankle: float = 0.1949  # R&E 1999 ankle, exp #2 * phi_A (plantarflexion +)
    ankle_n_knee: float = 0.0008  # R&E 1999 ankle, exp #2 * phi_K
    ankle_offset: float = -1.792  # R&E 1999 ankle, additive constant, N m
    # --- Anderson 1999 Table G.2 via Falisse 3dpredictsim, hip adduction (OpenSim + add.) ---
    add_k1: float = -0.03  # Anderson 1999 / 3dpredictsim hip adduction k1, N m
    add_k2: float = 14.94  # Anderson 1999 / 3dpredictsim hip adduction k2, 1/rad
    add_k3: float = 0.03  # Anderson 1999 / 3dpredictsim hip adduction k3, N m
    add_k4: float = -14.94  # Anderson 1999 / 3dpredictsim hip adduction k4, 1/rad
    add_theta1: float = -0.5  # Anderson 1999 / 3dpredictsim hip adduction lower, rad
    add_theta2: float = 0.5  # Anderson 1999 / 3dpredictsim hip adduction upper, rad
    # --- Anderson 1999 Table G.2 via Falisse 3dpredictsim, hip rotation (+ internal) ---
    rot_k1: float = -0.03  # Anderson 1999 / 3dpredictsim hip rotation k1, N m
    rot_k2: float = 14.94  # Anderson 1999 / 3dpredictsim hip rotation k2, 1/rad
    rot_k3: float = 0.03  # Anderson 1999 / 3dpredictsim hip rotation k3, N m
    rot_k4: float = -14.94  # Anderson 1999 / 3dpredictsim hip rotation k4, 1/rad
    rot_theta1: float = -0.92  # Anderson 1999 / 3dpredictsim hip rotation lower, rad
    rot_theta2: float = 0.92  # Anderson 1999 / 3dpredictsim hip rotation upper, rad
    # --- mid-range stiffness of hip rotation and ab/adduction (ours [U], see docstring) ---
    rot_stiffness: float = 5.0  # N m/rad
    abd_stiffness: float = 5.0  # N m/rad
    # --- viscous damping, PredSim createCasadi_PassTorq: 0.1 N m s/rad per joint ---
    damping: tuple[float, ...] | float = (0.1,) * N_JOINTS
    # --- switch: False drops every elastic moment (damping only), e.g. for energy checks ---
    elastic: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.elastic, bool):
            raise ConfigError(
                f"PassiveParameters.elastic must be True or False, got {self.elastic!r}"
            )
        for f in fields(self):
            if f.name in ("damping", "elastic"):
                continue
            val = getattr(self, f.name)
            if not is_real(val):
                raise ConfigError(
                    f"PassiveParameters.{f.name} must be a finite number, got {val!r}"
                )
            if not math.isfinite(val):
                raise ConfigError(
                    f"PassiveParameters.{f.name} must be a finite number, got {val!r}"
                )
        d = self.damping
        if isinstance(d, (int, float)) and not isinstance(d, bool):
            d = (float(d),) * N_JOINTS
        try:
            d = tuple(float(v) for v in d)  # type: ignore[union-attr]
        except (TypeError, ValueError):
            raise ConfigError(
                f"PassiveParameters.damping must be a number or {N_JOINTS} numbers "
                f"(N m s/rad), got {self.damping!r}"
            ) from None
        if len(d) != N_JOINTS:
            raise ConfigError(
                f"PassiveParameters.damping must have {N_JOINTS} entries (one per joint), "
                f"got {len(d)}: {self.damping!r}"
            )
        for i, v in enumerate(d):
            if not (math.isfinite(v) and v >= 0.0):
                raise ConfigError(
                    f"PassiveParameters.damping[{i}] must be a finite number >= 0 "
                    f"N m s/rad, got {v!r}"
                )
        object.__setattr__(self, "damping", d)


def _column(x: object, name: str) -> ca.SX | ca.MX | ca.DM:
    """x as a (5, 1) CasADi column; numpy/lists become DM."""
    if not isinstance(x, (ca.SX, ca.MX, ca.DM)):
        arr = np.asarray(x, dtype=float)
        if arr.size != N_JOINTS:
            raise ConfigError(f"{name} must have {N_JOINTS} entries, got shape {arr.shape}")
        return ca.DM(arr.reshape(N_JOINTS, 1))
    if x.numel() != N_JOINTS:
        raise ConfigError(f"{name} must have {N_JOINTS} entries, got shape {x.shape}")
    return ca.reshape(x, N_JOINTS, 1)


def _limit(q, k1: float, k2: float, k3: float, k4: float, theta1: float, theta2: float):
    """Anderson/Falisse limit moment T = k1 e^{k2 (q - theta2)} + k3 e^{k4 (q - theta1)}."""
    return k1 * ca.exp(k2 * (q - theta2)) + k3 * ca.exp(k4 * (q - theta1))


def riener_moments(phi_h, phi_k, phi_a, p: PassiveParameters):
    """(M_hip, M_knee, M_ankle), N m, in the PAPER's conventions (angles in deg,
    phi_A plantarflexion +, each moment positive in its + angle direction)."""
    m_hip = (
        ca.exp(p.hip_p0 + p.hip_p_knee * phi_k + p.hip_p_hip * phi_h)
        - ca.exp(p.hip_n0 + p.hip_n_knee * phi_k + p.hip_n_hip * phi_h)
        + p.hip_offset
    )
    m_knee = (
        ca.exp(p.knee_p0 + p.knee_p_ankle * phi_a + p.knee_p_knee * phi_k + p.knee_p_hip * phi_h)
        - ca.exp(p.knee_n0 + p.knee_n_ankle * phi_a + p.knee_n_knee * phi_k + p.knee_n_hip * phi_h)
        + p.knee_offset
        + ca.exp(p.knee_x0 + p.knee_x_knee * phi_k)
    )
    m_ankle = (
        ca.exp(p.ankle_p0 + p.ankle_p_ankle * phi_a + p.ankle_p_knee * phi_k)
        - ca.exp(p.ankle_n0 + p.ankle_n_ankle * phi_a + p.ankle_n_knee * phi_k)
        + p.ankle_offset
    )
    return m_hip, m_knee, m_ankle


def passive_elastic(q, params: PassiveParameters | None = None):
    """(5, 1) elastic passive torque, N m, in our q order and signs (no damping)."""
    p = params if params is not None else PassiveParameters()
    q = _column(q, "q")
    if not p.elastic:
        return 0.0 * q
    q_flex, q_abd, q_rot, q_knee, q_ankle = (q[i] for i in range(N_JOINTS))
    phi_h = _DEG * q_flex
    phi_k = _DEG * q_knee
    phi_a = -_DEG * q_ankle  # paper: plantarflexion +; ours: dorsiflexion +
    m_hip, m_knee, m_ankle = riener_moments(phi_h, phi_k, phi_a, p)
    tau_rot = _limit(q_rot, p.rot_k1, p.rot_k2, p.rot_k3, p.rot_k4, p.rot_theta1, p.rot_theta2)
    # OpenSim hip_adduction = -abduction; its torque (+ toward adduction) flipped back.
    tau_abd = -_limit(-q_abd, p.add_k1, p.add_k2, p.add_k3, p.add_k4, p.add_theta1,
                      p.add_theta2)
    tau_rot = tau_rot - p.rot_stiffness * q_rot
    tau_abd = tau_abd - p.abd_stiffness * q_abd
    # M_ankle is + toward plantarflexion = -q5 direction.
    return ca.vertcat(m_hip, tau_abd, tau_rot, m_knee, -m_ankle)


def passive_torque(q, qd, params: PassiveParameters | None = None):
    """(5, 1) passive torque, N m: elastic moments minus viscous damping d * qd."""
    p = params if params is not None else PassiveParameters()
    qd = _column(qd, "qd")
    d = ca.DM(np.asarray(p.damping, dtype=float).reshape(N_JOINTS, 1))
    return passive_elastic(q, p) - d * qd


def passive_torque_function(params: PassiveParameters | None = None) -> ca.Function:
    """SX Function ``passive_torque(q, qd) -> tau`` (5,) N m."""
    q = ca.SX.sym("q", N_JOINTS)
    qd = ca.SX.sym("qd", N_JOINTS)
    tau = passive_torque(q, qd, params)
    return ca.Function("passive_torque", [q, qd], [tau], ["q", "qd"], ["tau"])
