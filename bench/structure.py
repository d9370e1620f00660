"""Structure counts of ``dtrepro/`` (issue: consolidation), measured with ``ast``.

- functions longer than ``--max-lines`` (default 120) lines, with their length;
- imports of ``dtrepro.figures`` from ``dtrepro/stages/`` (stages must not drive figures);
- positional ``None`` placeholders in calls (``f(a, None, b)``: arguments bound by position);
- duplicated defaults: a library dataclass field or keyword default whose name is also a field of
  a config section (``dtrepro/config/``) — the same setting with a second default that can drift.

Run: ``python bench/structure.py`` (exit 0 always; prints the counts and the offenders).
"""

from __future__ import annotations

import argparse
import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "dtrepro"


def _modules() -> list[Path]:
    return sorted(p for p in PACKAGE.rglob("*.py") if "__pycache__" not in p.parts)


def long_functions(max_lines: int) -> list[tuple[str, int]]:
    out = []
    for path in _modules():
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                n = node.end_lineno - node.lineno + 1
                if n > max_lines:
                    out.append((f"{path.relative_to(ROOT)}:{node.lineno} {node.name}", n))
    return sorted(out, key=lambda item: -item[1])


def stage_figure_imports() -> list[str]:
    out = []
    for path in sorted((PACKAGE / "stages").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            if any(n == "dtrepro.figures" or n.startswith("dtrepro.figures.") for n in names):
                out.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    return out


def positional_none_placeholders() -> list[str]:
    out = []
    for path in _modules():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Call):
                args = node.args
                for arg in args[:-1]:  # a None followed by more positionals
                    if _is_none(arg):
                        out.append(f"{path.relative_to(ROOT)}:{node.lineno}")
                        break
    return out


def _config_fields() -> set[str]:
    names = set()
    for path in sorted((PACKAGE / "config").glob("*.py")):
        names |= _class_fields(ast.parse(path.read_text()))
    return names


def _class_fields(tree: ast.Module) -> set[str]:
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ClassDef) and _is_section(node):
            for item in node.body:
                if isinstance(item, ast.AnnAssign) and isinstance(item.target, ast.Name):
                    names.add(item.target.id)
    return names


def _is_section(node: ast.ClassDef) -> bool:
    """A schema class (a subclass of ``Strict`` or pydantic's ``BaseModel``), not a dataclass."""
    return any(isinstance(b, ast.Name) and b.id in ("Strict", "BaseModel") for b in node.bases)


def _is_none(node: ast.expr) -> bool:
    return isinstance(node, ast.Constant) and node.value is None


def duplicated_defaults() -> list[str]:
    """Library dataclass fields / keyword arguments with a non-None default named like a config
    field (``dtrepro/config/`` itself and the CLI's options are not library defaults)."""
    fields = _config_fields()
    out = []
    for path in _modules():
        if "config" in path.relative_to(PACKAGE).parts[:1] or path.name == "cli.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ClassDef):
                for item in node.body:
                    if (
                        isinstance(item, ast.AnnAssign)
                        and isinstance(item.target, ast.Name)
                        and item.value is not None
                        and not _is_none(item.value)
                        and item.target.id in fields
                    ):
                        out.append(f"{path.relative_to(ROOT)}:{item.lineno} {node.name}."
                                   f"{item.target.id}")
            elif isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                a = node.args
                pos = a.posonlyargs + a.args
                with_default = list(zip(pos[len(pos) - len(a.defaults):], a.defaults, strict=True))
                with_default += [
                    (arg, d) for arg, d in zip(a.kwonlyargs, a.kw_defaults, strict=True) if d
                ]
                for arg, default in with_default:
                    if arg.arg in fields and not _is_none(default):
                        where = f"{path.relative_to(ROOT)}:{node.lineno}"
                        out.append(f"{where} {node.name}({arg.arg}=)")
    return out


def _unwrap(annotation):
    """The type under ``Annotated[...]`` and ``X | None``; a union of several models stays."""
    import types
    import typing

    while True:
        origin = typing.get_origin(annotation)
        if origin is typing.Annotated:
            annotation = typing.get_args(annotation)[0]
        elif origin in (typing.Union, types.UnionType):
            members = [a for a in typing.get_args(annotation) if a is not type(None)]
            if len(members) != 1:
                return annotation
            annotation = members[0]
        else:
            return annotation


def literal_switches() -> list[str]:
    """Dotted paths of every ``Literal`` switch of the scenario schema.

    A field typed ``Literal[...]`` is a switch at its path; a union of sections told apart by a
    ``kind`` discriminator is one switch at ``<path>.kind`` (each member's own ``Literal`` kind
    is its tag, not a switch); list items are walked without an index. ``thresholds`` is the
    acceptance bar (a comparison per metric), not a switch of the method, and is not walked.
    """
    import typing

    from pydantic import BaseModel

    from dtrepro.config import Scenario

    def is_model(tp) -> bool:
        return isinstance(tp, type) and issubclass(tp, BaseModel)

    out: set[str] = set()

    def walk(model, prefix: str, tag: str | None = None) -> None:
        for name, field in model.model_fields.items():
            if name == tag:
                continue
            path = f"{prefix}{name}"
            tp = _unwrap(field.annotation)
            if typing.get_origin(tp) is list:
                tp = _unwrap(typing.get_args(tp)[0])
            members = [m for m in typing.get_args(tp) if is_model(m)]
            if typing.get_origin(tp) is typing.Literal:
                out.add(path)
            elif is_model(tp):
                walk(tp, path + ".")
            elif members:
                out.add(f"{path}.kind")
                for member in members:
                    walk(member, path + ".", tag="kind")

    for name, field in Scenario.model_fields.items():
        tp = _unwrap(field.annotation)
        if name != "thresholds" and is_model(tp):
            walk(tp, name + ".")
    return sorted(out)


def unregistered_literal_switches() -> list[str]:
    """``Literal`` switches neither in ``readings.READINGS`` nor in ``ENGINEERING_OPTIONS``."""
    from dtrepro.readings import ENGINEERING_OPTIONS, READINGS

    known = {r.path for r in READINGS} | {o.path for o in ENGINEERING_OPTIONS}
    return [path for path in literal_switches() if path not in known]


# ------------------------------------------------------------------- policy inputs (issue 24)
#: class names that are policy, policy-input or IRL-settings types (isinstance on them is dispatch)
_POLICY_TYPE = re.compile(r"(Policy|PolicyInput|Input|IRLSettings)$")
#: words a policy input's name carries in place of ``thrust`` in its acceleration twin
_ACCELERATION_WORDS = {"accel", "acceleration", "policy", "learned"}


def _sources(sources: dict[str, str] | None) -> dict[str, str]:
    if sources is not None:
        return sources
    return {str(p.relative_to(ROOT)): p.read_text() for p in _modules()}


def _class_names(node: ast.expr) -> list[str]:
    if isinstance(node, ast.Tuple):
        return [name for elt in node.elts for name in _class_names(elt)]
    if isinstance(node, ast.Attribute):
        return [node.attr]
    if isinstance(node, ast.Name):
        return [node.id]
    return []


def isinstance_policy_dispatch(sources: dict[str, str] | None = None) -> list[str]:
    """``isinstance(x, C)`` calls whose class argument ``C`` (a name, an attribute or a tuple of
    them) is a policy, policy-input or IRL-settings type: a class name ending in ``Policy``,
    ``Input`` or ``IRLSettings``. ``sources`` maps a label to a module's source (default: every
    module of ``dtrepro/``)."""
    out = []
    for label, source in _sources(sources).items():
        for node in ast.walk(ast.parse(source)):
            if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
                    and node.func.id == "isinstance" and len(node.args) == 2
                    and any(_POLICY_TYPE.search(n) for n in _class_names(node.args[1]))):
                out.append(f"{label}:{node.lineno}")
    return out


def _name_words(name: str) -> list[str]:
    """``_compiled_thrust_step`` → [compiled, thrust, step]; ``ThrustIRLSettings`` → [thrust,
    irl, settings] (snake_case and CamelCase words, lower case)."""
    words = []
    for part in name.strip("_").split("_"):
        words += [w.lower() for w in re.findall(r"[A-Z]+(?![a-z])|[A-Z]?[a-z0-9]+", part)]
    return words


def parallel_policy_pairs(sources: dict[str, str] | None = None) -> list[str]:
    """Pairs of module-level functions / classes of one module that fork a policy input in two.

    A pair is a name X and a sibling Y (same module, both defined at module level) whose words
    (:func:`_name_words`) are X's with ``thrust`` inserted (``_rollout_step`` /
    ``_thrust_rollout_step``, ``IRLSettings`` / ``ThrustIRLSettings``) or substituted for one of
    ``accel``, ``acceleration``, ``policy``, ``learned`` at the same place
    (``casadi_vehicle_accel`` / ``casadi_vehicle_thrust``, ``LearnedPolicy`` / ``ThrustPolicy``,
    ``initial_policy_weights`` / ``initial_thrust_weights``). On ``main`` before issue 24 this
    counts 10 (8 in ``control.py``, 2 in ``simulate.py``). The implementations of one protocol
    living in modules of their own (``control/acceleration.py``, ``control/thrust.py``) are not
    siblings and are not counted. ``sources`` as in :func:`isinstance_policy_dispatch`."""
    out = []
    for label, source in _sources(sources).items():
        tree = ast.parse(source)
        names = [n.name for n in tree.body if isinstance(n, ast.FunctionDef | ast.ClassDef)]
        for y in names:
            wy = _name_words(y)
            if "thrust" not in wy:
                continue
            i = wy.index("thrust")
            rest = wy[:i] + wy[i + 1 :]
            for x in names:
                wx = _name_words(x)
                if "thrust" in wx:
                    continue
                substituted = (len(wx) == len(wy) and wx[:i] + wx[i + 1 :] == rest
                               and wx[i] in _ACCELERATION_WORDS)
                if wx == rest or substituted:
                    out.append(f"{label}: {x} / {y}")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--max-lines", type=int, default=120)
    args = parser.parse_args()
    sections = {
        f"functions > {args.max_lines} lines": [f"{n:4d}  {w}" for w, n in
                                                long_functions(args.max_lines)],
        "stage -> figures imports": stage_figure_imports(),
        "positional None placeholders": positional_none_placeholders(),
        "duplicated defaults (library default named like a config field)": duplicated_defaults(),
        "Literal switches neither readings nor engineering options":
            unregistered_literal_switches(),
        "isinstance dispatch on policy / policy-input / IRL-settings types":
            isinstance_policy_dispatch(),
        "parallel acceleration / thrust pairs": parallel_policy_pairs(),
    }
    for title, rows in sections.items():
        print(f"{title}: {len(rows)}")
        for row in rows:
            print(f"    {row}")


if __name__ == "__main__":
    main()
