"""Loading a scenario: YAML with duplicate keys refused, ``--set`` overrides walked along
the schema, validation with one-line errors, canonical JSON and its hash."""

from __future__ import annotations

import copy
import hashlib
import json
import re
import types
import typing
from pathlib import Path
from typing import Annotated, Any

import yaml
from pydantic import BaseModel, ValidationError

from dtrepro.config._base import (
    BUILTIN_SCENARIOS,
    SAFE_NAME,
    SCENARIO_DIR,
    ConfigError,
    FieldRuleError,
)
from dtrepro.config.retired import refuse_retired
from dtrepro.config.scenario import Scenario


# --------------------------------------------------------------------------- loading
def _format_error(err: ValidationError) -> str:
    """One line ``dotted.field: message`` for the first error (never ``<root>``)."""
    first = err.errors()[0]
    loc = [str(p) for p in first["loc"]]
    msg = first["msg"]
    rule = first.get("ctx", {}).get("error")
    if isinstance(rule, FieldRuleError):
        loc.append(rule.field)
        msg = rule.message
    elif first["type"] == "value_error":
        msg = msg.removeprefix("Value error, ")
    elif first["type"] == "extra_forbidden":
        msg = "unknown key"
    elif first["type"] == "missing":
        msg = "missing required key"
    more = len(err.errors()) - 1
    tail = f" (and {more} more)" if more else ""
    return f"{'.'.join(loc) or 'config'}: {msg}{tail}"


class _ScenarioLoader(getattr(yaml, "CSafeLoader", yaml.SafeLoader)):  # type: ignore[misc]
    """The safe loader (libyaml's parser where PyYAML has it, ~10x faster) reading ``1e-6`` as a
    number (below); duplicate keys are checked on the composed node tree by
    :func:`_refuse_duplicate_keys`."""


def _refuse_duplicate_keys(node: yaml.Node | None, path: str = "") -> None:
    """Raise :class:`ConfigError` naming the dotted key that a mapping gives twice (YAML: an
    error; PyYAML silently keeps the last)."""
    if isinstance(node, yaml.MappingNode):
        seen: set[str] = set()
        for key_node, value_node in node.value:
            key = str(key_node.value)
            dotted = f"{path}.{key}" if path else key
            if key in seen:
                line = key_node.start_mark.line + 1
                raise ConfigError(f"{dotted}: key given twice (line {line})")
            seen.add(key)
            _refuse_duplicate_keys(value_node, dotted)
    elif isinstance(node, yaml.SequenceNode):
        for index, item in enumerate(node.value):
            _refuse_duplicate_keys(item, f"{path}.{index}" if path else str(index))


_ScenarioLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)
"""YAML 1.2 reads ``1e-6`` as a number (YAML 1.1, PyYAML's default, as the string "1e-6")."""


def _yaml_load(text: str, where: str = "") -> Any:
    """Parse YAML ``text``; a key given twice raises :class:`ConfigError` (dotted under
    ``where``)."""
    loader = _ScenarioLoader(text)
    try:
        node = loader.get_single_node()
        _refuse_duplicate_keys(node, where)
        return None if node is None else loader.construct_document(node)
    finally:
        loader.dispose()


def _parse_override(item: str) -> tuple[list[str], Any]:
    if "=" not in item:
        raise ConfigError(f"--set {item!r}: expected key.path=value")
    key, raw = item.split("=", 1)
    path = key.strip().split(".")
    if not key.strip() or any(not p for p in path):
        raise ConfigError(f"--set {item!r}: empty key or empty part in {key!r}")
    try:
        value = _yaml_load(raw, key.strip())
    except yaml.YAMLError as exc:
        raise ConfigError(f"{key}: cannot parse value {raw!r} (--set)") from exc
    return path, value


def _schema_type(annotation: Any) -> Any:
    """The type under ``Annotated[...]`` and ``X | None`` (the non-None member).

    A union of several sections (told apart by ``kind``) is returned as the tuple of its members.
    """
    while True:
        origin = typing.get_origin(annotation)
        if origin is Annotated:
            annotation = typing.get_args(annotation)[0]
        elif origin in (typing.Union, types.UnionType):
            members = [a for a in typing.get_args(annotation) if a is not type(None)]
            if len(members) > 1 and all(_is_model(m) for m in members):
                return tuple(members)
            annotation = members[0]
        else:
            return annotation


def _is_model(tp: Any) -> bool:
    return isinstance(tp, type) and issubclass(tp, BaseModel)


def _is_section(tp: Any) -> bool:
    """A section: a model, or a union of models told apart by ``kind``."""
    return _is_model(tp) or isinstance(tp, tuple)


def _tag(member: type[BaseModel]) -> Any:
    """The member's ``kind`` value (its ``Literal``'s one value), or None."""
    field = member.model_fields.get("kind")
    return None if field is None else typing.get_args(field.annotation)[0]


def _union_member(members: tuple, node: Any, part: str, dotted: str, where: str) -> Any:
    """The member of a ``kind`` union that ``node`` (the data at that section) selects.

    The data's ``kind`` selects it; without one, the only member that has ``part``, or the
    member that is the field's default (the first that has ``part``).
    """
    kind = node.get("kind") if isinstance(node, dict) else None
    if kind is not None:
        chosen = [m for m in members if _tag(m) == kind]
        if not chosen:
            raise ConfigError(f"{dotted.rsplit('.', 1)[0]}.kind: unknown kind {kind!r} ({where})")
        return chosen[0]
    having = [m for m in members if part in m.model_fields]
    if not having:
        raise ConfigError(f"{dotted}: unknown key ({where})")
    return having[0]


def _node_kind(members: tuple, node: dict) -> Any:
    """The ``kind`` the data at a union section selects: its own, else the default member's (the
    union's first, as :func:`dtrepro.config._base.default_kind` fills it in)."""
    return node.get("kind", _tag(members[0]))


def _child_type(tp: Any, part: str, dotted: str, where: str, node: Any = None) -> Any:
    """The schema type of ``part`` under ``tp`` (a model, a ``kind`` union or a list).

    ``node`` is the data at ``tp`` (it selects a union's member); one-line error otherwise.
    """
    if isinstance(tp, tuple):
        tp = _union_member(tp, node, part, dotted, where)
    if _is_model(tp):
        if part not in tp.model_fields:
            raise ConfigError(f"{dotted}: unknown key ({where})")
        return _schema_type(tp.model_fields[part].annotation)
    if typing.get_origin(tp) is list:
        return _schema_type(typing.get_args(tp)[0])
    parent = dotted.rsplit(".", 1)[0]
    raise ConfigError(f"{dotted}: {parent} is a single value, not a section or list ({where})")


def _list_index(node: list, part: str, dotted: str, where: str) -> int:
    if re.fullmatch(r"-\d+", part):
        raise ConfigError(f"{dotted}: negative index ({where}); indices count from 0")
    if not part.isdigit():
        raise ConfigError(f"{dotted}: a list needs an index 0..{len(node) - 1} ({where})")
    index = int(part)
    if index >= len(node):
        raise ConfigError(
            f"{dotted}: index {index} out of range: the list has {len(node)} entries ({where})"
        )
    return index


def _apply_one(out: dict[str, Any], path: list[str], value: Any, where: str) -> None:
    """Set ``path`` to ``value`` in ``out``, walking the schema alongside the data.

    Setting the ``kind`` of a section with alternatives to another alternative replaces the
    section with ``{kind: value}`` (the new alternative at its schema defaults): the knobs of the
    one it had belong to no other. Overrides apply in order, so a knob of the new alternative is
    given after its ``kind``.
    """
    node: Any = out
    tp: Any = Scenario
    for depth, part in enumerate(path):
        dotted = ".".join(path[: depth + 1])
        child_tp = _child_type(tp, part, dotted, where, node)
        last = depth == len(path) - 1
        if isinstance(node, list):
            index = _list_index(node, part, dotted, where)
            if last:
                node[index] = value
                return
            node = node[index]
        elif isinstance(node, dict):
            if last and part == "kind" and isinstance(tp, tuple) and value != _node_kind(tp, node):
                node.clear()  # another alternative: the knobs set for this one do not belong to it
                node[part] = value
                return
            if last:
                node[part] = value
                return
            if node.get(part) is None and _is_section(child_tp):
                node[part] = {}
            node = node.get(part, [])
        else:
            raise ConfigError(f"{dotted}: {'.'.join(path[:depth])} is not a section ({where})")
        tp = child_tp


def apply_overrides(data: dict[str, Any], overrides: list[str] | tuple[str, ...]) -> dict[str, Any]:
    """Return a copy of ``data`` with ``key.path=value`` overrides applied (values parsed as YAML).

    List elements are addressed by a non-negative index, e.g. ``swarm.target_m.2=-0.3``. Every
    path is checked against the :class:`Scenario` schema as it is walked: an unknown key, an index
    out of range, a negative index or indexing into a single value raise :class:`ConfigError`
    naming the dotted path.
    """
    out = copy.deepcopy(data)
    for item in overrides:
        path, value = _parse_override(item)
        retired: Any = value
        for part in reversed(path):
            retired = {part: retired}
        refuse_retired(retired)  # a removed key is refused by name, not as an unknown one
        _apply_one(out, path, value, f"--set {item}")
    return out


def scenario_path(name_or_path: str) -> Path:
    """Resolve ``pool|lake|sea`` (shipped in ``dtrepro/scenarios/``) or a YAML path.

    Unknown names and missing files raise :class:`ConfigError`.
    """
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml"):
        if not p.is_file():
            raise ConfigError(f"scenario file not found: {p}")
        return p
    candidate = SCENARIO_DIR / f"{name_or_path}.yaml"
    if SAFE_NAME.fullmatch(name_or_path) and candidate.is_file():
        return candidate
    raise ConfigError(
        f"unknown scenario {name_or_path!r}: "
        f"use one of {', '.join(BUILTIN_SCENARIOS)} or a .yaml path"
    )


def read_scenario_file(path: Path) -> dict[str, Any]:
    """The mapping in a scenario YAML file: UTF-8, valid YAML, no key given twice."""
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror or exc})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise ConfigError(
            f"{path}: not UTF-8 (byte 0x{raw[exc.start]:02x} on line {line}); save it as UTF-8"
        ) from None
    try:
        data = _yaml_load(text)
    except ConfigError as exc:
        raise ConfigError(f"{exc} in {path}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}" if mark is not None else ""
        raise ConfigError(f"{path}: not valid YAML ({exc.__class__.__name__}{at})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: top level must be a mapping")
    return data


def load_scenario(
    name_or_path: str, overrides: list[str] | tuple[str, ...] = (), seed: int | None = None
) -> Scenario:
    """Load, override and validate a scenario; :class:`ConfigError` (one line) on failure."""
    data = read_scenario_file(scenario_path(name_or_path))
    data = apply_overrides(data, list(overrides))
    if seed is not None:
        data["seed"] = seed
    return validate_scenario(data)


def validate_scenario(data: dict[str, Any]) -> Scenario:
    """Validate a scenario mapping; :class:`ConfigError` naming the dotted field on failure.

    A retired value (:data:`dtrepro.config.retired.RETIRED`) is refused by name first.
    """
    refuse_retired(data)
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(_format_error(exc)) from None


def canonical_json(cfg: Scenario) -> str:
    """Canonical JSON of the resolved config (sorted keys, no whitespace)."""
    return json.dumps(cfg.model_dump(mode="json"), sort_keys=True, separators=(",", ":"))


def config_hash(cfg: Scenario) -> str:
    """SHA-256 of :func:`canonical_json`."""
    return hashlib.sha256(canonical_json(cfg).encode()).hexdigest()
