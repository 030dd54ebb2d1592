"""CasADi Functions that answer numbers with numpy arrays.

The model's Functions are built once, symbolically, and used two ways: inside other
symbolic expressions (an ODE, an NLP, code generation) and by a user with numbers. A
:class:`NumericFunction` wraps one so that both work:

    leg.mass_matrix(q)            # q a numpy array -> (5, 5) numpy array
    leg.mass_matrix(ca.SX.sym("q", 5))   # symbolic -> SX, as the Function gives it
    leg.mass_matrix.function      # the casadi.Function itself (map, jacobian, codegen)

Numeric results: a column vector becomes (n,), a 1 x 1 result a float, anything else a
2-D array; several outputs a tuple, named (keyword) calls a dict. Any other attribute
(``name()``, ``size_out``, ``map``, ``buffer``...) is the Function's.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

_SYMBOLIC = (ca.SX, ca.MX)


def to_numpy(value: Any) -> Any:
    """A DM as numpy: (n, 1) -> (n,), (1, 1) -> float, else 2-D; others unchanged."""
    if not isinstance(value, ca.DM):
        return value
    arr = np.array(value, dtype=float)
    if arr.shape == (1, 1):
        return float(arr[0, 0])
    if arr.ndim == 2 and arr.shape[1] == 1:
        return arr[:, 0]
    return arr


class NumericFunction:
    """A casadi.Function that returns numpy for numeric arguments (module docstring).

    Args:
        function: the Function to wrap.
    """

    __slots__ = ("function",)

    def __init__(self, function: ca.Function) -> None:
        if isinstance(function, NumericFunction):
            function = function.function
        self.function = function

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        out = self.function(*args, **kwargs)
        if any(isinstance(a, _SYMBOLIC) for a in (*args, *kwargs.values())):
            return out
        if isinstance(out, dict):
            return {k: to_numpy(v) for k, v in out.items()}
        if isinstance(out, (list, tuple)):
            return tuple(to_numpy(v) for v in out)
        return to_numpy(out)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.function, name)

    def __repr__(self) -> str:
        return f"NumericFunction({self.function!r})"


__all__ = ["NumericFunction", "to_numpy"]
