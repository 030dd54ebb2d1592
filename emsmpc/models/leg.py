"""The assembled FES leg ODE ``ode(x, u, p) -> xdot``, with joints optionally locked.

:class:`LegModel` puts together, from one description (subject, posture, stimulated
groups, locked joints), everything between stimulation and motion:

    u (n_stim) --recruitment--> r --activation--> a --torque--> tau_muscle
    tau = tau_muscle(a + a_vol) + tau_passive(q, qd) + tau_seat(q, qd) + tau_dist
    D(q) qdd + C(q, qd) qd + g(q) = tau

States, controls and parameters (SI, rad)::

    x = [q_f (n_q), qd_f (n_q), a (n_stim), fit (n_stim, only with fatigue)]
    u = stimulation intensity of each stimulated group, in [0, 1]
    p = [dstrength (n_stim), tau_dist (n_q), a_vol (n_stim)]

``q_f`` are the free joints (chain order); locked joints sit at fixed angles with zero
velocity. Stimulated groups appear in the canonical :data:`MUSCLE_GROUP_NAMES` order,
whatever order they were given in. ``dstrength_k`` is the relative change of group
k's strength (torque multiplier 1 + dstrength: -0.2 is a 20 % weaker muscle) and
``tau_dist`` an additive torque (N m) on each free joint, so a plant's mismatch or a
controller's disturbance estimate changes numbers, not the Function. ``a_vol_k`` is the
person's own (volitional) activation of group k, in [0, 1], added to the stimulated
activation before the torque (the sum capped at 1): the motor units the nervous system
recruits on top of those the stimulator does (a subject who helps, or resists through
the antagonist; measured by EMG). The nominal p is
all zeros, which is also the Function's default value of ``p``.

Locking: with joints L locked (qd_L = qdd_L = 0) the free joints F obey
D_FF(q) qdd_F = tau_F - h_F(q, qd), h = C qd + g; the constraint torques on L never
appear. h_F and the columns of D_FF come from the recursive Newton-Euler routine
(RNEA with qdd = 0 and with qdd = e_j at zero gravity and velocity), and the small
system is solved in SX (a division for one free joint). With nothing locked the
articulated-body algorithm of :class:`LowerLimb` is used (chosen by measurement,
``benchmarks/model_eval.py``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from enum import Enum
from types import SimpleNamespace

import casadi as ca
import numpy as np

from emsmpc.errors import ModelError, parse_choice
from emsmpc.models.lower_limb import LowerLimb, SolveMethod
from emsmpc.models.muscle import (
    MUSCLE_GROUP_NAMES,
    DeviceProfile,
    MuscleGroupParameters,
    activation_rate,
    fitness_rate,
    frequency_factor,
    muscle_group,
    muscle_torque,
    recruitment_inverse_table,
    recruitment_piecewise,
    recruitment_smooth,
    stimulation_for_recruitment,
)
from emsmpc.models.numeric import NumericFunction
from emsmpc.models.passive import PassiveParameters, passive_torque
from emsmpc.models.posture import Posture
from emsmpc.models.recursive import rnea
from emsmpc.models.seat import (
    SeatParameters,
    plane_height_for_equilibrium,
    seat_contact,
)
from emsmpc.models.subject import JOINT_NAMES, Subject

#: Recruitment at or below which the piecewise output map sends nothing (1e-4 of the
#: ramp: below a QP solver's accuracy and a stimulator's 1 mA step).
RECRUITMENT_ZERO = 1e-4


def _unit(v: np.ndarray) -> np.ndarray:
    """v clipped to [0, 1] with NaN as 0 (one pass; np.nan_to_num took 80 us here)."""
    v = np.asarray(v, dtype=float)
    return np.where(v > 0.0, np.minimum(v, 1.0), 0.0)  # NaN > 0 is False


class Recruitment(str, Enum):
    """Which recruitment curve r(u) the ODE uses.

    SMOOTH: the normalised softplus ramp (for optimisation: derivatives everywhere).
    PIECEWISE: Veltink's piecewise-linear ramp (for a plant).
    DIRECT: no curve, the input *is* the recruited fraction r in [0, 1]. An MPC
        prediction model in this form plans r; the smooth model's stimulation is then
        :meth:`LegModel.stimulation_for` (the inverse curve), so the two give the same
        motion. Planning in r keeps the activation dynamics linear in the control: the
        smooth curve is flat below threshold and above saturation, where a linearised
        QP sees no effect of u at all.
    """

    SMOOTH = "smooth"
    PIECEWISE = "piecewise"
    DIRECT = "direct"


class LegModel:
    """The FES-driven leg as one ODE; see the module docstring for x, u and p.

    Args:
        subject: the person (anthropometry, ranges of motion, muscle and seat
            overrides, electrodes); default the 75 kg, 1.75 m male reference.
        posture: "seated" (default, with the seat), "standing" or "supine".
        stimulated: the groups that are controls; default the subject's electrodes,
            else all ten. Groups on locked joints are an error.
        locked: joint name -> angle (rad) for joints held fixed; each angle must lie in
            the joint's range of motion.
        fatigue: add one fitness state per stimulated group (Riener).
        recruitment: "smooth" (default, for the NLP) or "piecewise" (for a plant).
        muscles: parameters per group; default the subject's.
        passive: passive-moment parameters; default :class:`PassiveParameters`.
        seat: seat parameters, or False for no seat; default the subject's seat when
            seated, none otherwise.
        device: the stimulator; its frequency sets the fatigue factor lambda(f).
        start_pose: (5,) rad, the full-leg pose the seat plane is placed for; default
            the posture's default pose with the locked angles in place.
        solve_method: forward-dynamics method of the unlocked model (see LowerLimb).

    Attributes:
        ode: Function ``leg_ode(x, u, p) -> xdot`` (SX; default p = nominal).
        outputs: Function ``leg_outputs(x, u, p) -> (qdd, tau_muscle, tau_passive,
            tau_seat, tau_total, seat_force, seat_depth, q_full, qd_full, tau_gravity)``;
            torques (n_q,) N m on the free joints (tau_total = muscle + passive + seat +
            the disturbance of p; tau_gravity = -g(q), gravity's own torque), seat terms
            (n_points,) N and m.
        energy: Function ``leg_energy(x) -> (T, V)``, J, kinetic and gravitational.
        nx, nu, np_, nq, n_stim: sizes.
        free_joints, stimulated, x_names, u_names, p_names: labels.
        p_nominal: (np_,) zeros.
        q_min, q_max: (n_q,) rad, range of motion of the free joints.
        seat_plane_height: m, or None without a seat.
        build_time_s: s, wall time of the construction.
    """

    def __init__(
        self,
        subject: Subject | None = None,
        posture: str | Posture = Posture.SEATED,
        *,
        stimulated: Sequence[str] | None = None,
        locked: Mapping[str, float] | None = None,
        fatigue: bool = False,
        recruitment: str | Recruitment = Recruitment.SMOOTH,
        muscles: Mapping[str, MuscleGroupParameters] | None = None,
        passive: PassiveParameters | None = None,
        seat: SeatParameters | bool | None = None,
        device: DeviceProfile | None = None,
        start_pose: Sequence[float] | None = None,
        solve_method: str | SolveMethod = SolveMethod.ABA,
    ) -> None:
        t0 = time.perf_counter()
        self._description = {
            "subject": subject, "posture": posture, "stimulated": stimulated,
            "locked": locked, "fatigue": fatigue, "recruitment": recruitment,
            "muscles": muscles, "passive": passive, "seat": seat, "device": device,
            "start_pose": start_pose, "solve_method": solve_method,
        }
        self.subject = subject if subject is not None else Subject()
        self.limb = LowerLimb(self.subject, posture, solve_method=solve_method)
        self.posture = self.limb.posture
        self.recruitment = parse_choice(Recruitment, recruitment, "recruitment", ModelError)
        self._inverse_tables: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self._curve_params: SimpleNamespace | None = None
        self.fatigue = bool(fatigue)
        self.device = device if device is not None else DeviceProfile()
        self.passive = passive if passive is not None else PassiveParameters()
        self.locked = self._checked_locks(locked or {})
        self.free_joints = tuple(j for j in JOINT_NAMES if j not in self.locked)
        if not self.free_joints:
            raise ModelError("at least one joint must be free; all five are locked")
        self._free_idx = [JOINT_NAMES.index(j) for j in self.free_joints]
        self.muscles = self._checked_muscles(muscles)
        self.stimulated = self._checked_stimulated(stimulated)
        self.start_pose = self._start_pose(start_pose)
        self.seat = self._seat_parameters(seat)

        self.nq = len(self.free_joints)
        self.n_stim = len(self.stimulated)
        self.nu = self.n_stim
        self.nx = 2 * self.nq + self.n_stim * (2 if self.fatigue else 1)
        self.np_ = 2 * self.n_stim + self.nq
        self.p_nominal = np.zeros(self.np_)
        self.q_min = self.limb.q_min[self._free_idx]
        self.q_max = self.limb.q_max[self._free_idx]
        self.x_names, self.u_names, self.p_names = self._names()
        self.seat_plane_height = (
            self._seat_plane_height() if self.seat is not None else None
        )
        self._build()
        self.build_time_s = time.perf_counter() - t0

    # -- description -------------------------------------------------------------------

    def _checked_locks(self, locked: Mapping[str, float]) -> dict[str, float]:
        out: dict[str, float] = {}
        for name, angle in locked.items():
            if name not in JOINT_NAMES:
                raise ModelError(
                    f"locked joint {name!r} is not a joint; joints are {list(JOINT_NAMES)}"
                )
            i = JOINT_NAMES.index(name)
            lo, hi = self.limb.q_min[i], self.limb.q_max[i]
            val = float(angle)
            if not (math.isfinite(val) and lo <= val <= hi):
                raise ModelError(
                    f"locked angle of {name} must lie in its range of motion "
                    f"[{math.degrees(lo):.1f}, {math.degrees(hi):.1f}] deg, got "
                    f"{math.degrees(val):.1f} deg"
                )
            out[name] = val
        return {j: out[j] for j in JOINT_NAMES if j in out}

    def _checked_muscles(
        self, muscles: Mapping[str, MuscleGroupParameters] | None
    ) -> dict[str, MuscleGroupParameters]:
        if muscles is None:
            muscles = self.subject.muscle_parameters()
        for name, prm in muscles.items():
            muscle_group(name)
            if prm.name != name:
                raise ModelError(f"muscles[{name!r}] holds the parameters of {prm.name!r}")
        return dict(muscles)

    def _checked_stimulated(self, stimulated: Sequence[str] | None) -> tuple[str, ...]:
        if stimulated is None:
            stimulated = self.subject.electrodes or MUSCLE_GROUP_NAMES
            # Default set: only the groups whose joint is free.
            stimulated = [
                g for g in stimulated if JOINT_NAMES[muscle_group(g).joint] not in self.locked
            ]
        if isinstance(stimulated, str):
            raise ModelError(f"stimulated must be a list of group names, got {stimulated!r}")
        names = list(stimulated)
        for g in names:
            grp = muscle_group(g)
            joint = JOINT_NAMES[grp.joint]
            if joint in self.locked:
                raise ModelError(
                    f"stimulated group {g!r} acts on {joint}, which is locked; free joints "
                    f"are {list(self.free_joints)}"
                )
            if g not in self.muscles:
                raise ModelError(f"no muscle parameters for stimulated group {g!r}")
        if len(set(names)) != len(names):
            raise ModelError(f"stimulated lists a group twice: {names}")
        if not names:
            raise ModelError("at least one muscle group must be stimulated")
        return tuple(g for g in MUSCLE_GROUP_NAMES if g in names)

    def _start_pose(self, start_pose: Sequence[float] | None) -> np.ndarray:
        q = np.array(self.limb.q_default if start_pose is None else start_pose, dtype=float)
        if q.shape != (len(JOINT_NAMES),) or not np.all(np.isfinite(q)):
            raise ModelError(f"start_pose must be 5 finite angles (rad), got {start_pose!r}")
        for name, angle in self.locked.items():
            q[JOINT_NAMES.index(name)] = angle
        return q

    def _seat_parameters(self, seat: SeatParameters | bool | None) -> SeatParameters | None:
        if seat is False:
            return None
        if seat is None:
            if self.posture is not Posture.SEATED:
                return None
            return self.subject.seat_parameters()
        if seat is True:
            return SeatParameters()
        if not isinstance(seat, SeatParameters):
            raise ModelError(f"seat must be SeatParameters, True, False or None, got {seat!r}")
        return seat

    def _names(self) -> tuple[tuple[str, ...], tuple[str, ...], tuple[str, ...]]:
        x = [*self.free_joints, *(f"{j}_rate" for j in self.free_joints)]
        x += [f"a_{g}" for g in self.stimulated]
        if self.fatigue:
            x += [f"fit_{g}" for g in self.stimulated]
        u = tuple(self.stimulated)
        p = [f"dstrength_{g}" for g in self.stimulated]
        p += [f"tau_dist_{j}" for j in self.free_joints]
        p += [f"a_vol_{g}" for g in self.stimulated]
        return tuple(x), u, tuple(p)

    def _seat_plane_height(self) -> float:
        if self.seat.plane_height is not None:
            return float(self.seat.plane_height)
        q0 = self.start_pose
        limb = self.limb
        hip = JOINT_NAMES.index("hip_flexion")
        g0 = float(np.array(limb.gravity_torque(q0)).ravel()[hip])
        tp = float(np.array(passive_torque(q0, np.zeros(5), self.passive)).ravel()[hip])
        return plane_height_for_equilibrium(
            limb.chain, limb.gravity, q0, g0 - tp, self.seat, hip_joint=hip
        )

    # -- symbols -----------------------------------------------------------------------

    def full_q(self, q_f, qd_f):
        """(5,) joint positions and velocities of the whole leg from the free ones."""
        q_parts, qd_parts, k = [], [], 0
        for j in JOINT_NAMES:
            if j in self.locked:
                q_parts.append(self.locked[j])
                qd_parts.append(0.0)
            else:
                q_parts.append(q_f[k])
                qd_parts.append(qd_f[k])
                k += 1
        return ca.vertcat(*q_parts), ca.vertcat(*qd_parts)

    def _build(self) -> None:
        nq, ns = self.nq, self.n_stim
        x = ca.SX.sym("x", self.nx)
        u = ca.SX.sym("u", self.nu)
        p = ca.SX.sym("p", self.np_)
        q_f, qd_f = x[:nq], x[nq : 2 * nq]
        a = x[2 * nq : 2 * nq + ns]
        fit = x[2 * nq + ns :] if self.fatigue else ca.SX.ones(ns)
        strength = 1.0 + p[:ns]
        tau_dist = p[ns : ns + nq]
        a_vol = p[ns + nq :]
        q, qd = self.full_q(q_f, qd_f)
        chain, gravity = self.limb.chain, self.limb.gravity

        recruit = {
            Recruitment.SMOOTH: recruitment_smooth,
            Recruitment.PIECEWISE: recruitment_piecewise,
            Recruitment.DIRECT: lambda v, _prm: v,
        }[self.recruitment]
        lam = frequency_factor(self.device.frequency_hz)
        tau_m = ca.SX.zeros(5)
        adot, fitdot = [], []
        for k, g in enumerate(self.stimulated):
            prm = self.muscles[g]
            j = prm.joint
            active = ca.fmin(a[k] + a_vol[k], 1.0)
            tau_m[j] += strength[k] * muscle_torque(active, q[j], qd[j], prm, fit[k])
            adot.append(activation_rate(a[k], recruit(u[k], prm), prm))
            if self.fatigue:
                fitdot.append(fitness_rate(fit[k], a[k], prm, lam))
        tau_p = passive_torque(q, qd, self.passive)
        if self.seat is not None:
            contact = seat_contact(chain, gravity, q, qd, self.seat, self.seat_plane_height)
            tau_s, f_s, d_s = contact.torque, contact.force, contact.depth
        else:
            tau_s, f_s, d_s = ca.SX.zeros(5), ca.SX.zeros(0), ca.SX.zeros(0)
        idx = self._free_idx
        tau_free = tau_m[idx] + tau_p[idx] + tau_s[idx] + tau_dist
        qdd = self._free_dynamics(q, qd, tau_free)
        # Gravity's torque on each free joint, -g(q) (inverse dynamics at rest, no load).
        tau_g = -rnea(chain, gravity, q, ca.SX.zeros(5), ca.SX.zeros(5))[idx]

        xdot = ca.cse(ca.vertcat(qd_f, qdd, *adot, *fitdot))
        self.ode = NumericFunction(ca.Function(
            "leg_ode", [x, u, p], [xdot], ["x", "u", "p"], ["xdot"],
            {"default_in": [0.0, 0.0, 0.0]},
        ))
        self.outputs = NumericFunction(ca.Function(
            "leg_outputs",
            [x, u, p],
            [qdd, tau_m[idx], tau_p[idx], tau_s[idx], tau_free, f_s, d_s, q, qd, tau_g],
            ["x", "u", "p"],
            ["qdd", "tau_muscle", "tau_passive", "tau_seat", "tau_total",
             "seat_force", "seat_depth", "q_full", "qd_full", "tau_gravity"],
            {"default_in": [0.0, 0.0, 0.0]},
        ))
        T = self.limb.kinetic_energy(q, qd)
        V = self.limb.potential_energy(q)
        self.energy = NumericFunction(
            ca.Function("leg_energy", [x], [T, V], ["x"], ["T", "V"]))

    def _free_dynamics(self, q: ca.SX, qd: ca.SX, tau_free: ca.SX) -> ca.SX:
        chain, gravity, idx = self.limb.chain, self.limb.gravity, self._free_idx
        if not self.locked:
            return self.limb.forward_dynamics(q, qd, tau_free)
        h = rnea(chain, gravity, q, qd, ca.SX.zeros(5))[idx]
        zero_g, zero = np.zeros(3), ca.SX.zeros(5)
        cols = []
        for j in idx:
            e = ca.SX.zeros(5)
            e[j] = 1.0
            cols.append(rnea(chain, zero_g, q, zero, e)[idx])
        D_ff = ca.horzcat(*cols)
        if len(idx) == 1:
            return (tau_free - h) / D_ff
        Dd, LT, perm = ca.ldl(D_ff)
        return ca.ldl_solve(tau_free - h, Dd, LT, perm)

    def variant(self, **changes: object) -> LegModel:
        """A new model from the same description with some constructor arguments changed,
        e.g. ``model.variant(recruitment="piecewise", fatigue=True)`` for a plant."""
        unknown = set(changes) - set(self._description)
        if unknown:
            raise ModelError(
                f"unknown LegModel argument(s) {sorted(unknown)}; allowed: "
                f"{sorted(self._description)}"
            )
        args = {**self._description, **changes}
        return LegModel(args.pop("subject"), args.pop("posture"), **args)

    # -- helpers for callers -----------------------------------------------------------

    def recruited(self, u: np.ndarray) -> np.ndarray:
        """The recruitment r (..., nu) of intensities u (..., nu) by this model's curve
        (u clipped to [0, 1], NaN read as 0)."""
        u = _unit(u)
        if self.recruitment is Recruitment.DIRECT:
            return u
        curve = (recruitment_smooth if self.recruitment is Recruitment.SMOOTH
                 else recruitment_piecewise)
        # Every group at once: the curves broadcast over the groups' parameter arrays.
        return np.asarray(curve(u, self._group_arrays()), dtype=float)

    def stimulation_for(self, r: np.ndarray) -> np.ndarray:
        """The intensities u (..., nu) this model's curve recruits to r (..., nu): the
        output map of a controller that plans on the DIRECT variant of this model. For
        the piecewise curve, r <= :data:`RECRUITMENT_ZERO` maps to u = 0 (not to any u
        below threshold): an optimiser's zero is zero only to its tolerance, and a
        1e-10 would otherwise switch the channel on at its threshold."""
        r = _unit(r)
        if self.recruitment is Recruitment.DIRECT:
            return r
        if self.recruitment is Recruitment.PIECEWISE:
            prm = self._group_arrays()
            ramp = prm.u_thr + r * (prm.u_sat - prm.u_thr)
            return np.where(r > RECRUITMENT_ZERO, ramp, 0.0)
        out = np.empty_like(r)
        for k, g in enumerate(self.stimulated):
            if g not in self._inverse_tables:
                self._inverse_tables[g] = recruitment_inverse_table(self.muscles[g])
            out[..., k] = stimulation_for_recruitment(r[..., k], self.muscles[g],
                                                      self._inverse_tables[g])
        return out

    def _group_arrays(self) -> SimpleNamespace:
        """The stimulated groups' recruitment parameters as (nu,) arrays (u_thr, u_sat,
        recruitment_sharpness), in the order of ``stimulated``, for the curves to
        broadcast over (built once)."""
        if self._curve_params is None:
            groups = [self.muscles[g] for g in self.stimulated]
            self._curve_params = SimpleNamespace(**{
                name: np.array([getattr(prm, name) for prm in groups], dtype=float)
                for name in ("u_thr", "u_sat", "recruitment_sharpness")})
        return self._curve_params

    def state(
        self,
        q: Sequence[float] | None = None,
        qd: Sequence[float] | None = None,
        a: Sequence[float] | float = 0.0,
        fit: Sequence[float] | float = 1.0,
    ) -> np.ndarray:
        """(nx,) state vector; q (n_q,) rad defaults to the start pose's free joints,
        qd (n_q,) rad/s to zero, a to 0 and fitness to 1."""
        q_v = self.start_pose[self._free_idx] if q is None else np.asarray(q, float)
        qd_v = np.zeros(self.nq) if qd is None else np.asarray(qd, float)
        parts = [q_v.ravel(), qd_v.ravel(), np.broadcast_to(np.asarray(a, float), self.n_stim)]
        if self.fatigue:
            parts.append(np.broadcast_to(np.asarray(fit, float), self.n_stim))
        x = np.concatenate(parts)
        if x.shape != (self.nx,):
            raise ModelError(f"state must have {self.nx} entries ({self.x_names}), got {x.shape}")
        return x

    def parameters(
        self,
        strength_scale: Sequence[float] | float = 1.0,
        tau_dist: Sequence[float] | float = 0.0,
        a_vol: Sequence[float] | float = 0.0,
    ) -> np.ndarray:
        """(np_,) parameter vector from a strength multiplier per stimulated group
        (1 nominal, 0.8 = 20 % weaker), a disturbance torque per free joint (N m) and a
        volitional activation per stimulated group (in [0, 1])."""
        scale = np.broadcast_to(np.asarray(strength_scale, float), self.n_stim)
        if np.any(~np.isfinite(scale)) or np.any(scale <= 0):
            raise ModelError(f"strength_scale must be finite and > 0, got {strength_scale!r}")
        dist = np.broadcast_to(np.asarray(tau_dist, float), self.nq)
        vol = np.broadcast_to(np.asarray(a_vol, float), self.n_stim)
        if np.any(~np.isfinite(vol)) or np.any((vol < 0) | (vol > 1)):
            raise ModelError(f"a_vol must be activations in [0, 1], got {a_vol!r}")
        return np.concatenate([scale - 1.0, dist, vol])

    def volitional_slice(self) -> slice:
        """Where a_vol sits in p."""
        return slice(self.n_stim + self.nq, self.np_)

    @property
    def x_min(self) -> np.ndarray:
        """(nx,) lower state bounds: q_min, -inf velocities, 0 activation and fitness."""
        return np.concatenate([self.q_min, np.full(self.nq, -np.inf),
                               np.zeros(self.nx - 2 * self.nq)])

    @property
    def x_max(self) -> np.ndarray:
        """(nx,) upper state bounds: q_max, +inf velocities, 1 activation and fitness."""
        return np.concatenate([self.q_max, np.full(self.nq, np.inf),
                               np.ones(self.nx - 2 * self.nq)])

    def slices(self) -> dict[str, slice]:
        """Where q, qd, a (and fit) sit in x."""
        nq, ns = self.nq, self.n_stim
        out = {"q": slice(0, nq), "qd": slice(nq, 2 * nq), "a": slice(2 * nq, 2 * nq + ns)}
        if self.fatigue:
            out["fit"] = slice(2 * nq + ns, 2 * nq + 2 * ns)
        return out

    def describe(self) -> str:
        """One line: free joints, stimulated groups, sizes."""
        return (
            f"LegModel({self.posture.value}, free={list(self.free_joints)}, "
            f"stimulated={list(self.stimulated)}, nx={self.nx}, nu={self.nu}, "
            f"np={self.np_}, fatigue={self.fatigue}, seat={self.seat is not None})"
        )
