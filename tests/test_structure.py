"""Structure bars of the consolidation (measured by ``bench/structure.py`` with ``ast``)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

_SPEC = importlib.util.spec_from_file_location(
    "structure", Path(__file__).resolve().parent.parent / "bench" / "structure.py"
)
structure = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(structure)


def test_no_function_over_120_lines():
    assert structure.long_functions(120) == []


def test_no_stage_imports_figures():
    assert structure.stage_figure_imports() == []


def test_no_positional_none_placeholders():
    assert structure.positional_none_placeholders() == []


def test_no_library_default_duplicates_a_config_default():
    """A setting the config defines has no second default in the library that could drift."""
    assert structure.duplicated_defaults() == []


def _dtrepro_imports(path: Path) -> set[str]:
    """Dotted modules a source file imports (``from dtrepro import x`` counts as
    ``dtrepro.x``), found with ``ast`` anywhere in the file."""
    import ast

    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            found.add(node.module)
            found.update(f"{node.module}.{alias.name}" for alias in node.names)
    return found


_PACKAGE = Path(__file__).resolve().parent.parent / "dtrepro"


def test_no_estimator_module_imports_the_judge():
    """The truth boundary: what reads the truth to judge an estimate (oracle fits, data floor)
    lives in ``dtrepro/flow_judge.py``, which no module of ``dtrepro/estimation/`` imports."""
    modules = sorted((_PACKAGE / "estimation").glob("*.py"))
    assert len(modules) >= 10
    offending = [p.name for p in modules
                 if any(m == "dtrepro.flow_judge" or m.startswith("dtrepro.flow_judge.")
                        for m in _dtrepro_imports(p))]
    assert offending == []
    # nor at run time: importing the whole estimator does not load the judge
    import subprocess
    import sys

    loaded = subprocess.run(
        [sys.executable, "-c", "import sys, dtrepro.estimation, dtrepro.stages.survey; "
         "print('dtrepro.flow_judge' in sys.modules)"],
        capture_output=True, text=True, check=True).stdout.strip()
    assert loaded == "False"


def test_the_least_squares_solver_is_numpy_only():
    """``estimation/lsq.py`` is generic damped least squares: no vehicle model, configuration,
    survey log or CasADi."""
    imports = _dtrepro_imports(_PACKAGE / "estimation" / "lsq.py")
    forbidden = ("casadi", "dtrepro.config", "dtrepro.dynamics", "dtrepro.survey",
                 "dtrepro.estimation.twin_model", "dtrepro.estimation.settings")
    assert not [m for m in imports if m.startswith(forbidden)]


def test_only_the_twin_model_imports_casadi_in_the_estimator():
    modules = sorted((_PACKAGE / "estimation").glob("*.py"))
    assert [p.name for p in modules if "casadi" in _dtrepro_imports(p)] == ["twin_model.py"]


def test_no_estimator_module_is_over_600_lines():
    sizes = {p.name: len(p.read_text().splitlines())
             for p in (_PACKAGE / "estimation").glob("*.py")}
    assert max(sizes.values()) <= 600, sizes
