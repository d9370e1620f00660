"""The backend seam: one op vocabulary for the numpy and the CasADi evaluation of a model.

Every expression of the models (eq 1 in :mod:`dtrepro.dynamics`, eq 2-3 in :mod:`dtrepro.flow`,
the controller kernels of eq 10 in :mod:`dtrepro.control`) is written once, against an ``ops``
argument, and evaluated either on numpy arrays (:data:`NUMPY`, vectorised over vehicles, points or
neurons) or on CasADi symbols (:data:`CASADI`, compiled to C by :mod:`dtrepro.compiled`). The two
namespaces have the same names with the same meaning:

========================= ============================== ===============================
name                      numpy                          CasADi
========================= ============================== ===============================
``where(c, a, b)``        ``np.where``                   ``ca.if_else``
``fmin``, ``fmax``        ``np.minimum``, ``np.maximum`` ``ca.fmin``, ``ca.fmax``
``fabs``, ``sqrt``        ``np.abs``, ``np.sqrt``        ``ca.fabs``, ``ca.sqrt``
``sign``, ``exp``         ``np.sign``, ``np.exp``        ``ca.sign``, ``ca.exp``
``sin``, ``cos``          ``np.sin``, ``np.cos``         ``ca.sin``, ``ca.cos``
``atan2``                 ``np.arctan2``                 ``ca.atan2``
``logical_and``           ``np.logical_and``             ``ca.logic_and``
``sum_last(a)``           ``a.sum(axis=-1)``             ``ca.sum2`` (sum over columns)
========================= ============================== ===============================

This module holds no science; it imports only numpy and CasADi (editing it invalidates the
compiled libraries of every model module, as it should: :func:`dtrepro.compiled.compiled_build`).
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

__all__ = ["CASADI", "NUMPY", "Ops"]


def _sum_last_axis(a: Any) -> Any:
    return np.sum(a, axis=-1)


class Ops:
    """An op vocabulary (the names of the table in the module docstring)."""

    def __init__(self, name: str, **functions: Any) -> None:
        self.name = name
        for key, fn in functions.items():
            setattr(self, key, fn)

    def __repr__(self) -> str:
        return f"Ops({self.name!r})"


#: each op's numpy and CasADi function (the table of the module docstring)
_OPS: dict[str, tuple[Any, Any]] = {
    "where": (np.where, ca.if_else),
    "fmin": (np.minimum, ca.fmin),
    "fmax": (np.maximum, ca.fmax),
    "fabs": (np.abs, ca.fabs),
    "sqrt": (np.sqrt, ca.sqrt),
    "sign": (np.sign, ca.sign),
    "exp": (np.exp, ca.exp),
    "sin": (np.sin, ca.sin),
    "cos": (np.cos, ca.cos),
    "atan2": (np.arctan2, ca.atan2),
    "logical_and": (np.logical_and, ca.logic_and),
    "sum_last": (_sum_last_axis, ca.sum2),
}

NUMPY = Ops("numpy", **{name: pair[0] for name, pair in _OPS.items()})
CASADI = Ops("casadi", **{name: pair[1] for name, pair in _OPS.items()})
