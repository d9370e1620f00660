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


NUMPY = Ops(
    "numpy",
    where=np.where,
    fmin=np.minimum,
    fmax=np.maximum,
    fabs=np.abs,
    sqrt=np.sqrt,
    sign=np.sign,
    exp=np.exp,
    sin=np.sin,
    cos=np.cos,
    atan2=np.arctan2,
    logical_and=np.logical_and,
    sum_last=_sum_last_axis,
)

CASADI = Ops(
    "casadi",
    where=ca.if_else,
    fmin=ca.fmin,
    fmax=ca.fmax,
    fabs=ca.fabs,
    sqrt=ca.sqrt,
    sign=ca.sign,
    exp=ca.exp,
    sin=ca.sin,
    cos=ca.cos,
    atan2=ca.atan2,
    logical_and=ca.logic_and,
    sum_last=ca.sum2,
)
