"""The safety layer's limiter as CasADi expressions, for the generated C step.

:func:`limit_expr` is the stateless part of
:meth:`emsmpc.controllers.safety.SafetyLayer.limit` (non-finite -> 0, clamp to
[0, u_cap], an increase of at most ``du_max`` above the previous output read the same
way), written once for :mod:`emsmpc.embedded.step_functions` (its ``output`` map) and
for :func:`limiter_function`, which generates it alone so a test can compare the
compiled C with the Python layer on any floats. Not covered: a ceiling lowered by
:meth:`SafetyLayer.set_ceiling` (the end of a session, run from Python) and the RoM
guard (the caller's, on the raw measurement).
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from emsmpc.controllers.safety import SafetyLayer

__all__ = ["limit_expr", "limiter_function"]


#: The largest finite double: |v| <= this is False exactly for NaN and +-inf.
_DBL_MAX = float(np.finfo(float).max)


def _static(v: Any, cap: np.ndarray) -> Any:
    """Non-finite -> 0, then clamp to [0, cap].

    The finiteness test is ``|v| <= DBL_MAX`` (False for NaN and +-inf). The earlier
    ``v - v == 0`` is simplified away by CasADi (SX and MX fold v - v to 0), which let
    +inf through as the cap and read a non-finite u_prev as the cap instead of 0.
    """
    return ca.fmin(ca.fmax(ca.if_else(ca.fabs(v) <= _DBL_MAX, v, 0.0), 0.0), cap)


def limit_expr(u: Any, u_prev: Any, cap: np.ndarray, du_max: float) -> Any:
    """(nu,) the limited intensity: min(static(u), static(u_prev) + du_max).

    Args:
        u, u_prev: (nu,) CasADi symbols or expressions, the request and the previous
            output.
        cap: (nu,) the ceiling per channel (``SafetyLayer.u_cap``), in [0, 1].
        du_max: the largest increase per sample (``SafetyLimits.du_max``), > 0.
    """
    return ca.fmin(_static(u, cap), _static(u_prev, cap) + float(du_max))


def limiter_function(safety: SafetyLayer, name: str = "emsmpc_limiter") -> ca.Function:
    """``name(u[nu], u_prev[nu]) -> u_out[nu]``: :func:`limit_expr` with the layer's
    u_cap and du_max, as an SX Function that generates C."""
    u, prev = ca.SX.sym("u", safety.nu), ca.SX.sym("u_prev", safety.nu)
    out = limit_expr(u, prev, np.asarray(safety.u_cap, float), safety.limits.du_max)
    return ca.Function(name, [u, prev], [out], ["u", "u_prev"], ["u_out"])
