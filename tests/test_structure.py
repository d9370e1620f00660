"""Structure bars of the consolidation (measured by ``bench/structure.py`` with ``ast``)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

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




def test_no_import_cycle_between_files():
    """No two ``dtrepro`` files import each other, directly or round a loop (function-level
    imports included)."""
    assert structure.import_cycles() == []


def test_every_module_has_a_layer():
    """Each module of ``dtrepro/`` is placed in a layer of docs/architecture.md (``LAYERS``)."""
    assert structure.unmapped_modules() == []


def test_upward_imports_at_most_nine():
    """Imports from a lower layer of docs/architecture.md to a higher one: at most 9 (16 before
    the context module took the stages' and the writer's imports of the runner)."""
    upward = structure.upward_imports()
    assert len(upward) <= 9, upward


def test_layer_of_places_known_modules():
    assert structure.layer_of("dtrepro") == "root"
    assert structure.layer_of("dtrepro.config.flow") == "settings"
    assert structure.layer_of("dtrepro.context") == "files"
    assert structure.layer_of("dtrepro._topology_dcmst") == "algorithms"
    assert structure.layer_of("dtrepro.stages.flow") == "stages"
    assert structure.layer_of("dtrepro.figures.sweep_fig") == "presentation"
    assert structure.layer_of("dtrepro.nowhere") is None


def test_no_module_over_1200_lines():
    """No module over 1,200 lines outside the ``_topology_*`` kernels."""
    assert structure.module_lines_over(1200) == []


def test_no_session_in_the_package():
    """Docstrings say what the code does; its history lives in docs/benchmarks.md."""
    assert structure.session_mentions() == []


def test_duplicate_pairs_of_ten_lines_at_most_two():
    """The ``duplicates`` command finds at most 2 pairs of places sharing >= 10 lines."""
    pairs = structure.duplicate_pairs(10)
    if pairs is None:
        pytest.skip("the `duplicates` command is not installed")
    assert len(pairs) <= 2, pairs

# ------------------------------------------------------------------- policy inputs (issue 24)
def test_no_isinstance_dispatch_on_policy_types():
    """The loop and the stage call the policy input's methods; none asks which input it holds."""
    assert structure.isinstance_policy_dispatch() == []
    probe = {"probe.py": "if isinstance(policy, ThrustPolicy):\n    pass\n"
                         "ok = isinstance(x, (int, dtrepro.control.ThrustInput))\n"
                         "fine = isinstance(x, float)\n"}
    assert structure.isinstance_policy_dispatch(probe) == ["probe.py:1", "probe.py:3"]


def test_no_parallel_acceleration_thrust_pairs():
    """Each policy input is one object in a module of its own: no module-level name X with a
    sibling X-with-thrust (the counter finds the forks it was built on)."""
    assert structure.parallel_policy_pairs() == []
    probe = {"probe.py": "def _rollout_step(): ...\ndef _thrust_rollout_step(): ...\n"
                         "def casadi_vehicle_accel(): ...\ndef casadi_vehicle_thrust(): ...\n"
                         "class LearnedPolicy: ...\nclass ThrustPolicy: ...\n"
                         "def hold_thrust(): ...\n"}
    assert structure.parallel_policy_pairs(probe) == [
        "probe.py: _rollout_step / _thrust_rollout_step",
        "probe.py: casadi_vehicle_accel / casadi_vehicle_thrust",
        "probe.py: LearnedPolicy / ThrustPolicy",
    ]


def test_no_module_over_1200_lines_in_the_controller():
    for path in sorted((structure.PACKAGE / "control").glob("*.py")):
        assert len(path.read_text().splitlines()) <= 1200, path
    for name in ("simulate.py", "twin.py", "irl.py", "barriers.py"):
        assert len((structure.PACKAGE / name).read_text().splitlines()) <= 1200, name


def test_every_controller_and_comm_switch_is_registered():
    """Every ``Literal`` switch under ``control`` / ``comm`` is a reading or an engineering
    option."""
    left = [p for p in structure.unregistered_literal_switches()
            if p.split(".")[0] in ("control", "comm")]
    assert left == []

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
    # nor through another module: the estimator's transitive dtrepro imports (the package's
    # docstring may name the judge; its imports may not)
    from dtrepro.compiled import module_source_files

    reached = set(module_source_files("dtrepro.estimation"))
    assert "estimation.lsq" in reached and "flow_judge" not in reached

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


def test_no_flat_prefixed_fields_in_the_control_config():
    """The knobs of each policy input and barrier form live in a section of their own
    (``control.policy``, ``control.irl``, ``control.barrier``), not behind a name prefix."""
    assert structure.flat_prefixed_control_fields() == []


def test_no_shipped_scenario_sets_a_knob_behind_a_closed_gate():
    """Inert keys: a shipped scenario names no estimator knob whose gate its own settings close
    (a knob of another ``kind`` alternative is already an unknown key)."""
    from dtrepro.config import SCENARIO_DIR, EstimatorConfig, load_scenario, read_scenario_file

    gated = EstimatorConfig._GATED
    checked = 0
    for path in sorted(SCENARIO_DIR.glob("*.yaml")):
        raw = read_scenario_file(path).get("flow", {}).get("estimator", {})
        estimator = load_scenario(str(path)).flow.estimator
        inert = [k for k, (_, is_open) in gated.items() if k in raw and not is_open(estimator)]
        assert inert == [], f"{path.name}: {inert}"
        checked += 1
    assert checked >= 6
