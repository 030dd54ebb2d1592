"""The 5-DoF lower limb: kinematics and Euler-Lagrange dynamics as CasADi Functions.

``LowerLimb(subject, posture)`` describes the leg (de Leva segments, the
corrected DH chain, gravity for the posture) and builds every Function once,
in SX, with named inputs and outputs. Each Function takes numpy arrays or
CasADi symbols:

    leg = LowerLimb(Subject(mass=75.0, height=1.75), posture="seated")
    D = leg.mass_matrix(q)                 # (5, 5) kg m^2
    qdd = leg.forward_dynamics(q, qd, tau)  # (5,) rad/s^2

Joint order in q is ``joint_names``; angles in rad.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from enum import Enum
from functools import cached_property

import casadi as ca
import numpy as np

from emsmpc.errors import ModelError, parse_choice
from emsmpc.models.chain import KinematicChain, leg5_chain
from emsmpc.models.kinematics import frame_transforms, point_jacobian, point_position
from emsmpc.models.lagrange import LagrangianTerms, christoffel_coriolis, lagrangian_terms
from emsmpc.models.numeric import NumericFunction
from emsmpc.models.posture import Posture
from emsmpc.models.recursive import aba, rnea
from emsmpc.models.subject import Subject


class SolveMethod(str, Enum):
    """How forward dynamics solves D(q) qdd = tau - C qd - g (chosen by measurement).

    ABA: Featherstone's articulated-body recursion, O(n), never forms D (default:
        the fewest nodes for qdd and for its Jacobian, see the benchmark).
    LDL: CasADi's symbolic LDL' of the n x n D inside the SX graph
        (O(n^3/6) scalar nodes, no pivoting needed since D is SPD).
    QR: CasADi's symbolic ``solve`` (QR) in SX.
    LINSOL: an MX graph calling a numeric sparse LDL (``ldl`` linsol) at run time.
    See ``benchmarks/model_eval.py`` for the measured cost of each.
    """

    ABA = "aba"
    LDL = "ldl"
    QR = "qr"
    LINSOL = "linsol"


class BiasMethod(str, Enum):
    """How the bias torque h = C(q, qd) qd + g(q) of the hot path is formed.

    RNEA: recursive Newton-Euler with qdd = 0 (default; ~300 scalar operations).
    LAGRANGE: derivatives of the Lagrangian's D(q) and V(q) (~4000 operations).
    Both agree to rounding (tests); ``benchmarks/model_eval.py`` measures them.
    """

    RNEA = "rnea"
    LAGRANGE = "lagrange"


def _solve(D: ca.SX, b: ca.SX, method: SolveMethod) -> ca.SX:
    if method is SolveMethod.LDL:
        Dd, LT, p = ca.ldl(D)
        return ca.ldl_solve(b, Dd, LT, p)
    if method is SolveMethod.QR:
        return ca.solve(D, b)
    raise ModelError(f"solve method {method} is not an SX method")


class LowerLimb:
    """The leg model: segments, chain, posture and its CasADi Functions.

    Args:
        subject: anthropometry and overrides; default the 75 kg, 1.75 m male.
        posture: "seated" (default), "standing" or "supine"; sets gravity in {0}.
        chain: a kinematic chain to use instead of the subject's leg5 chain.
        solve_method: how forward dynamics solves for qdd (see :class:`SolveMethod`).
        bias_method: how C qd + g is formed on the hot path (see :class:`BiasMethod`).

    Attributes:
        joint_names: names of q's entries, in order.
        q_min, q_max: (n,) rad, range of motion.
        gravity: (3,) m/s^2 in {0}.
        build_time_s: wall time spent building the Functions in the constructor.
    """

    def __init__(
        self,
        subject: Subject | None = None,
        posture: str | Posture = Posture.SEATED,
        chain: KinematicChain | None = None,
        solve_method: str | SolveMethod = SolveMethod.ABA,
        bias_method: str | BiasMethod = BiasMethod.RNEA,
    ) -> None:
        t0 = time.perf_counter()
        self.subject = subject if subject is not None else Subject()
        self.posture = Posture.parse(posture)
        self.segments = self.subject.segments()
        self.chain = chain if chain is not None else leg5_chain(
            self.segments, self.subject.hip_half_width_m, self.subject.range_of_motion
        )
        self.solve_method = parse_choice(SolveMethod, solve_method, "solve_method", ModelError)
        self.bias_method = parse_choice(BiasMethod, bias_method, "bias_method", ModelError)
        self.gravity = self.posture.gravity
        self.n = self.chain.n
        self._terms: LagrangianTerms = lagrangian_terms(self.chain, self.gravity)
        self._jacobian_cache: dict[tuple[int, tuple[float, ...]], ca.Function] = {}
        self._build()
        self.build_time_s = time.perf_counter() - t0

    # -- description ---------------------------------------------------------

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self.chain.joint_names

    @property
    def frame_names(self) -> tuple[str, ...]:
        """Names of frames {1}..{n+1}."""
        return self.chain.frame_names

    @property
    def q_min(self) -> np.ndarray:
        return self.chain.q_min

    @property
    def q_max(self) -> np.ndarray:
        return self.chain.q_max

    @property
    def q_default(self) -> np.ndarray:
        """(n,) rad, the posture's default pose (for the leg5 chain)."""
        q = self.posture.default_q
        if q.shape[0] != self.n:
            return np.zeros(self.n)
        return q

    # -- Functions -----------------------------------------------------------

    def _build(self) -> None:
        t = self._terms
        q, qd, n = t.q, t.qd, self.n
        qdd = ca.SX.sym("qdd", n)
        tau = ca.SX.sym("tau", n)
        poses = frame_transforms(self.chain, q)
        names = [f"T{i}" for i in range(1, n + 2)]
        F = ca.Function
        self.forward_kinematics = NumericFunction(
            F("forward_kinematics", [q], poses, ["q"], names))
        self.mass_matrix = NumericFunction(F("mass_matrix", [q], [t.D], ["q"], ["D"]))
        self.gravity_torque = NumericFunction(F("gravity_torque", [q], [t.g], ["q"], ["g"]))
        self.coriolis_torque = NumericFunction(
            F("coriolis_torque", [q, qd], [t.Cqd], ["q", "qd"], ["Cqd"]))
        if self.bias_method is BiasMethod.RNEA:
            h = rnea(self.chain, self.gravity, q, qd, ca.SX.zeros(n))
            tau_id = rnea(self.chain, self.gravity, q, qd, qdd)
        else:
            h = t.Cqd + t.g
            tau_id = t.D @ qdd + h
        self.nonlinear_effects = NumericFunction(
            F("nonlinear_effects", [q, qd], [h], ["q", "qd"], ["h"]))
        self.inverse_dynamics = NumericFunction(
            F("inverse_dynamics", [q, qd, qdd], [tau_id], ["q", "qd", "qdd"], ["tau"]))
        self.kinetic_energy = NumericFunction(
            F("kinetic_energy", [q, qd], [t.T], ["q", "qd"], ["T"]))
        self.potential_energy = NumericFunction(
            F("potential_energy", [q], [t.V], ["q"], ["V"]))
        self.forward_dynamics = NumericFunction(self._forward_dynamics(q, qd, tau, t.D, h))

    def _forward_dynamics(
        self, q: ca.SX, qd: ca.SX, tau: ca.SX, D: ca.SX, h: ca.SX
    ) -> ca.Function:
        names = (["q", "qd", "tau"], ["qdd"])
        if self.solve_method is SolveMethod.LINSOL:
            dh = ca.Function("dynamics_terms", [q, qd], [D, h])
            qm, qdm, taum = (ca.MX.sym(s, self.n) for s in ("q", "qd", "tau"))
            Dm, hm = dh(qm, qdm)
            qdd = ca.solve(Dm, taum - hm, "ldl")
            return ca.Function("forward_dynamics", [qm, qdm, taum], [qdd], *names)
        # cse merges the repeated sin/cos and products of D and h (~20 % fewer nodes).
        if self.solve_method is SolveMethod.ABA:
            qdd = ca.cse(aba(self.chain, self.gravity, q, qd, tau))
            return ca.Function("forward_dynamics", [q, qd, tau], [qdd], *names)
        qdd = ca.cse(_solve(D, tau - h, self.solve_method))
        return ca.Function("forward_dynamics", [q, qd, tau], [qdd], *names)

    @cached_property
    def coriolis_matrix(self) -> NumericFunction:
        """(q, qd) -> C (n, n), N m s/rad, from the Christoffel symbols of D."""
        t = self._terms
        C = christoffel_coriolis(t.D, t.q, t.qd)
        return NumericFunction(
            ca.Function("coriolis_matrix", [t.q, t.qd], [C], ["q", "qd"], ["C"]))

    def point_position(
        self, frame: int | str, point: Sequence[float] = (0.0, 0.0, 0.0)
    ) -> NumericFunction:
        """q -> (3,) m, position in {0} of ``point`` (m, in frame ``frame``)."""
        k = self.chain.frame_index(frame)
        q = self._terms.q
        p = point_position(frame_transforms(self.chain, q)[k - 1], np.asarray(point, float))
        return NumericFunction(
            ca.Function(f"position_{self.frame_names[k - 1]}", [q], [p], ["q"], ["p"]))

    def jacobian(
        self, frame: int | str, point: Sequence[float] = (0.0, 0.0, 0.0)
    ) -> NumericFunction:
        """q -> (6, n) geometric Jacobian of a point fixed in ``frame``.

        ``frame`` is an index 1..n+1 or a name ("toe", "knee", "thigh", a
        joint name...); ``point`` (m) is given in that frame, default its
        origin. Rows: linear velocity (3) then angular velocity (3), in {0}.
        """
        k = self.chain.frame_index(frame)
        return self._jacobian(k, tuple(float(v) for v in point))

    def _jacobian(self, k: int, point: tuple[float, ...]) -> NumericFunction:
        cache = self._jacobian_cache
        if (k, point) not in cache:
            q = self._terms.q
            poses = frame_transforms(self.chain, q)
            pe = point_position(poses[k - 1], np.asarray(point))
            J = point_jacobian(self.chain, poses, k, pe)
            cache[(k, point)] = NumericFunction(ca.Function(
                f"jacobian_{self.frame_names[k - 1]}", [q], [J], ["q"], ["J"]))
        return cache[(k, point)]

    def frame_velocity(
        self, frame: int | str, point: Sequence[float] = (0.0, 0.0, 0.0)
    ) -> NumericFunction:
        """(q, qd) -> (6,) [linear m/s; angular rad/s] in {0} of a point fixed in ``frame``."""
        J = self.jacobian(frame, point)
        q, qd = self._terms.q, self._terms.qd
        return NumericFunction(ca.Function(
            f"velocity_{J.name()[len('jacobian_'):]}", [q, qd], [J(q) @ qd], ["q", "qd"], ["v"]
        ))

    # -- export --------------------------------------------------------------

    def to_urdf(self, name: str = "emsmpc_leg5") -> str:
        """The model as URDF text (joint positions equal q); write it with
        :func:`emsmpc.io.write_urdf`."""
        from emsmpc.models.urdf import chain_to_urdf

        return chain_to_urdf(self.chain, name=name)
