"""Pipeline stages: each maps (config, input artifacts) to output artifacts via the runner.

``STAGES`` maps a stage name to its function ``(cfg, ctx) -> None``; ``PIPELINE`` is the order of
``dtrepro run``. Stage modules are imported lazily so ``--help`` stays fast.
"""

from __future__ import annotations

from collections.abc import Callable
from importlib import import_module
from typing import Any

PIPELINE = ("flow", "topology", "sim", "energy")

_MODULES = {"flow": "flow", "topology": "topology", "sim": "simulate", "energy": "energy"}


class _Lazy(dict):
    def __missing__(self, key: str) -> Callable[..., Any]:
        if key not in _MODULES:
            raise KeyError(key)
        fn = import_module(f"dtrepro.stages.{_MODULES[key]}").run
        self[key] = fn
        return fn


STAGES: dict[str, Callable[..., Any]] = _Lazy()
