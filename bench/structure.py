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
        if isinstance(node, ast.ClassDef):
            for item in node.body:
                if isinstance(item, ast.AnnAssign) and isinstance(item.target, ast.Name):
                    names.add(item.target.id)
    return names


def _is_none(node: ast.expr) -> bool:
    return isinstance(node, ast.Constant) and node.value is None


def duplicated_defaults() -> list[str]:
    """Library dataclass fields / keyword arguments with a non-None default named like a config
    field (``dtrepro/config/`` itself and the CLI's option declarations are not library defaults)."""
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
    }
    for title, rows in sections.items():
        print(f"{title}: {len(rows)}")
        for row in rows:
            print(f"    {row}")


if __name__ == "__main__":
    main()
