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
