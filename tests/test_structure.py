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


_WAITS = "waits for the estimation/control split"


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


@pytest.mark.xfail(strict=False, reason=_WAITS)
def test_no_module_over_1200_lines():
    """No module over 1,200 lines outside the ``_topology_*`` kernels."""
    assert structure.module_lines_over(1200) == []


@pytest.mark.xfail(strict=False, reason=_WAITS)
def test_no_session_in_the_package():
    """Docstrings say what the code does; its history lives in docs/benchmarks.md."""
    assert structure.session_mentions() == []


@pytest.mark.xfail(strict=False, reason=_WAITS)
def test_duplicate_pairs_of_ten_lines_at_most_two():
    """The ``duplicates`` command finds at most 2 pairs of places sharing >= 10 lines."""
    pairs = structure.duplicate_pairs(10)
    if pairs is None:
        pytest.skip("the `duplicates` command is not installed")
    assert len(pairs) <= 2, pairs
