"""Values and keys that were removed from the schema, refused by name.

A value kept only to replay an earlier state of the code is retired rather than kept: git keeps
the code, ``docs/benchmarks.md`` keeps its numbers, and a scenario that still sets it stops with
one line saying so (exit 2), instead of a generic "unknown key" or "input should be ...".

To retire a value: remove it from its ``Literal`` (or the key from its section) and add a
:class:`Retired` entry here naming the dotted path, the value (``None`` for the whole key) and
where its numbers are recorded.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from dtrepro.config._base import ConfigError


@dataclass(frozen=True)
class Retired:
    """One retired config value (or key).

    Attributes
    ----------
    path : str
        Dotted key path in the scenario mapping (``"control.policy.behaviour_policy"``).
    value : Any
        The retired value; ``None`` retires the key whatever its value.
    record : str
        Where the numbers it gave are recorded (a ``docs/benchmarks.md`` section) and what
        replaced it.
    """

    path: str
    value: Any
    record: str


_BEHAVIOUR_RECORD = (
    "the thrust IRL's exploration always rides on the hand PD (control.policy.initial_kp, "
    "initial_kd); riding on the initial policy W_τ⁰ ('initial') was reached by no shipped "
    "scenario, sweep or test and no numbers were recorded for it (the thrust learner's numbers: "
    "docs/benchmarks.md, the paper's readings as defaults, 'What each helper branch changed')"
)

RETIRED: tuple[Retired, ...] = (
    Retired(path="control.policy.behaviour_policy", value=None, record=_BEHAVIOUR_RECORD),
    Retired(path="control.thrust_behaviour_policy", value=None, record=_BEHAVIOUR_RECORD),
)


def _lookup(data: Any, path: str) -> tuple[bool, Any]:
    node = data
    for part in path.split("."):
        if not isinstance(node, dict) or part not in node:
            return False, None
        node = node[part]
    return True, node


def refuse_retired(data: dict[str, Any], retired: tuple[Retired, ...] = RETIRED) -> None:
    """Raise :class:`ConfigError` (one line naming the field) if ``data`` sets a retired value.

    Parameters
    ----------
    data : dict
        The raw scenario mapping (after ``--set`` overrides), before validation.
    retired : tuple of Retired
        The registry to check (the module's :data:`RETIRED` unless a test passes another).
    """
    for entry in retired:
        present, value = _lookup(data, entry.path)
        if present and (entry.value is None or value == entry.value):
            what = "key" if entry.value is None else f"value {entry.value!r}"
            raise ConfigError(f"{entry.path}: the {what} was removed; {entry.record}")
