"""Structure counts of ``dtrepro/`` (issue: consolidation), measured with ``ast``.

- functions longer than ``--max-lines`` (default 120) lines, with their length;
- imports of ``dtrepro.figures`` from ``dtrepro/stages/`` (stages must not drive figures);
- positional ``None`` placeholders in calls (``f(a, None, b)``: arguments bound by position);
- duplicated defaults: a library dataclass field or keyword default whose name is also a field of
  a config section (``dtrepro/config/``) — the same setting with a second default that can drift.
- import cycles between files and upward imports against the layers of docs/architecture.md
  (:data:`LAYERS`), by ``ast`` imports, function-level ones included;
- modules over 1,200 lines (outside the ``_topology_*`` kernels), the word "session" in
  ``dtrepro/``, and the pairs of places the ``duplicates`` command finds sharing 10 or more lines.

Run: ``python bench/structure.py`` (exit 0 always; prints the counts and the offenders).
"""

from __future__ import annotations

import argparse
import ast
import re
import shutil
import subprocess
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
                if (
                    isinstance(item, ast.AnnAssign)
                    and isinstance(item.target, ast.Name)
                    and not _is_tag(item.annotation)
                ):
                    names.add(item.target.id)
    return names


def _is_tag(annotation: ast.expr) -> bool:
    """``Literal["x"]`` with one value: a union member's discriminator tag, not a setting."""
    return (
        isinstance(annotation, ast.Subscript)
        and isinstance(annotation.value, ast.Name)
        and annotation.value.id == "Literal"
        and isinstance(annotation.slice, ast.Constant)
    )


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


def flat_prefixed_control_fields() -> list[str]:
    """Fields of ``ControlConfig`` namespaced only by a name prefix (``thrust_*``, ``barrier_*``,
    ``irl_*``): knobs of one alternative that belong in a section of their own."""
    from dtrepro.config import ControlConfig

    return [name for name in ControlConfig.model_fields
            if name.startswith(("thrust_", "barrier_", "irl_"))]


# --------------------------------------------------------------------------- import structure

LAYERS: dict[str, tuple[str, ...]] = {
    "root": ("__init__",),
    "settings": ("config", "readings", "sizing"),
    "files": ("context",),
    "models": ("dynamics", "flow", "formation", "survey_plan", "energy", "backend"),
    "algorithms": ("estimation", "survey", "topology", "_topology_*", "topology_io", "irl",
                   "control", "twin", "compiled", "oceans", "barriers"),
    "loop": ("simulate", "channel", "exchange"),
    "metrics": ("metrics", "check", "flow_judge", "channel_summary"),
    "stages": ("stages",),
    "runner": ("runner",),
    "presentation": ("figures", "report", "sweep", "cli"),
}
"""The layers of docs/architecture.md, lowest first: a module (or package, by the first name of
its path under ``dtrepro/``; ``*`` matches a prefix) may import only modules of its own layer or
of a layer above it in this dict. ``root`` is ``dtrepro/__init__.py`` (environment knobs, the
version)."""


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path: Path, known: set[str]) -> list[tuple[str, int]]:
    """The ``dtrepro`` modules ``path`` imports (every ``import`` statement, function-level ones
    included), each with the line of its statement; ``from pkg import name`` counts as an import
    of ``pkg.name`` where that is a module, of ``pkg`` otherwise."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        targets: set[str] = set()
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            for alias in node.names:
                sub = f"{module}.{alias.name}"
                targets.add(sub if sub in known else module)
        elif isinstance(node, ast.Import):
            targets = {alias.name for alias in node.names}
        out += [(t, node.lineno) for t in sorted(targets & known) if t != name]
    return out


def _import_graph() -> dict[str, list[tuple[str, int]]]:
    paths = {_module_name(p): p for p in _modules()}
    return {name: _imports(path, set(paths)) for name, path in paths.items()}


def import_cycles() -> list[list[str]]:
    """Groups of ``dtrepro`` modules that import each other in a cycle (strongly connected
    components of the file import graph with more than one module), each sorted."""
    graph = {m: sorted({t for t, _ in deps}) for m, deps in _import_graph().items()}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    out: list[list[str]] = []

    def visit(node: str) -> None:  # Tarjan's algorithm
        index[node] = low[node] = len(index)
        stack.append(node)
        for nxt in graph[node]:
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            group = []
            while True:
                member = stack.pop()
                group.append(member)
                if member == node:
                    break
            if len(group) > 1:
                out.append(sorted(group))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return sorted(out)


def layer_of(module: str) -> str | None:
    """The layer of :data:`LAYERS` a dotted ``dtrepro`` module belongs to (None if unmapped)."""
    parts = module.split(".")[1:] or ["__init__"]
    for layer, names in LAYERS.items():
        for name in names:
            if parts[0] == name or (name.endswith("*") and parts[0].startswith(name[:-1])):
                return layer
    return None


def unmapped_modules() -> list[str]:
    """``dtrepro`` modules no entry of :data:`LAYERS` places in a layer."""
    return sorted(m for m in _import_graph() if layer_of(m) is None)


def upward_imports() -> list[str]:
    """Import statements from a module of a lower layer of :data:`LAYERS` to one of a higher
    layer (``path:line importer -> imported``); unmapped modules are not counted."""
    rank = {layer: i for i, layer in enumerate(LAYERS)}
    out = []
    for module, deps in sorted(_import_graph().items()):
        own = layer_of(module)
        for target, line in deps:
            other = layer_of(target)
            if own is not None and other is not None and rank[other] > rank[own]:
                out.append(f"{module}:{line} ({own}) -> {target} ({other})")
    return out


def module_lines_over(limit: int) -> list[tuple[str, int]]:
    """Modules of ``dtrepro/`` longer than ``limit`` lines, outside the ``_topology_*`` kernels
    (numba kernels kept whole so they compile as one unit), longest first."""
    out = []
    for path in _modules():
        if path.name.startswith("_topology_"):
            continue
        n = len(path.read_text().splitlines())
        if n > limit:
            out.append((str(path.relative_to(ROOT)), n))
    return sorted(out, key=lambda item: -item[1])


def session_mentions() -> list[str]:
    """Lines of ``dtrepro/**/*.py`` with the word "session" or "sessions" (any case): the code's
    history belongs in docs/benchmarks.md, not in its docstrings. A name that only contains it
    (``subprocess.Popen(start_new_session=True)``) is not the word."""
    word = re.compile(r"\bsessions?\b", re.IGNORECASE)
    out = []
    for path in _modules():
        for number, line in enumerate(path.read_text().splitlines(), start=1):
            if word.search(line):
                out.append(f"{path.relative_to(ROOT)}:{number}")
    return out


_DUPLICATE_ROW = re.compile(r"^D\d+\s+(\S+:\d+-\d+)\s+~\s+(\S+:\d+-\d+)(.*)$")


def duplicate_pairs(min_lines: int = 10) -> list[str] | None:
    """The pairs of places in ``dtrepro/`` sharing ``min_lines`` or more identical or same-shape
    lines, as the ``duplicates`` command lists them (``a.py:10-24 ~ b.py:40-54 ...``, at most 50);
    None if that command is not installed."""
    exe = shutil.which("duplicates")
    if exe is None:
        return None
    done = subprocess.run(
        [exe, "--min-lines", str(min_lines), "--repo", "dtrepro", "--most", "50"],
        cwd=ROOT, capture_output=True, text=True, timeout=300, check=False,
    )
    rows = [_DUPLICATE_ROW.match(line.strip()) for line in done.stdout.splitlines()]
    return [f"{m.group(1)} ~ {m.group(2)}{m.group(3)}" for m in rows if m]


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


def _is_union_alternative(node: ast.stmt) -> bool:
    """A schema class tagged ``kind: Literal["x"]``: one alternative of a config section told
    apart by ``kind`` (``control.policy``'s thrust and acceleration knobs), not a fork."""
    return isinstance(node, ast.ClassDef) and _is_section(node) and any(
        isinstance(item, ast.AnnAssign) and isinstance(item.target, ast.Name)
        and item.target.id == "kind" and _is_tag(item.annotation) for item in node.body)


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
        names = [n.name for n in tree.body if isinstance(n, ast.FunctionDef | ast.ClassDef)
                 and not _is_union_alternative(n)]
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
        "flat prefixed fields in ControlConfig": flat_prefixed_control_fields(),
        "import cycles between files": [" <-> ".join(c) for c in import_cycles()],
        "upward imports (against docs/architecture.md's layers)": upward_imports(),
        "modules without a layer": unmapped_modules(),
        "modules over 1200 lines (outside _topology_*)": [f"{n:5d}  {w}" for w, n in
                                                           module_lines_over(1200)],
        '"session" in dtrepro/': session_mentions(),
        "isinstance dispatch on policy / policy-input / IRL-settings types":
            isinstance_policy_dispatch(),
        "parallel acceleration / thrust pairs": parallel_policy_pairs(),
    }
    pairs = duplicate_pairs(10)
    missing = " (the duplicates command is missing)" if pairs is None else ""
    sections[f"duplicates pairs of >= 10 lines{missing}"] = pairs or []
    for title, rows in sections.items():
        print(f"{title}: {len(rows)}")
        for row in rows:
            print(f"    {row}")


if __name__ == "__main__":
    main()
