"""The estimator's registries (dtrepro.estimation): every entry reachable from the config, every
config value registered, an unknown name one clear error, and no start logic in the stage."""

from __future__ import annotations

import ast
import typing
from pathlib import Path

import numpy as np
import pytest

from dtrepro import estimation as est
from dtrepro.config import EstimatorConfig, EstimatorFamilyConfig, load_scenario
from dtrepro.estimation import eq7, lsq, placements, sampling, starts, twin_model

ROOT = Path(__file__).resolve().parents[1]


def _values(model, name: str) -> set[str]:
    return set(typing.get_args(model.model_fields[name].annotation))


def test_every_start_is_reachable_from_the_config_and_every_start_name_is_registered():
    names = {"data"} | _values(EstimatorConfig, "start_strategy")
    assert set(est.START_STRATEGIES) == names
    reached = {EstimatorConfig(start_strategy=s, family={"start": "truth_layout"}).start_name
               for s in _values(EstimatorConfig, "start_strategy")}
    assert reached | {EstimatorConfig().start_name} == names


@pytest.mark.parametrize(("registry", "model", "field"), [
    (placements.CENTRE_PLACEMENTS, EstimatorFamilyConfig, "centre_placement"),
    (starts.SCREEN_SCORES, EstimatorFamilyConfig, "screen_score"),
    (lsq.STEP_STRATEGIES, EstimatorConfig, "method"),
    (lsq.LM_ACCELERATIONS, EstimatorConfig, "lm_acceleration"),
    (eq7.FREE_PARAMETERS, EstimatorConfig, "free"),
    (sampling.SURFACE_BAND_RULES, EstimatorConfig, "surface_band_samples"),
    (twin_model.BACKENDS, EstimatorConfig, "backend"),
])
def test_each_registry_holds_exactly_the_values_its_config_switch_offers(registry, model, field):
    assert set(registry) == _values(model, field)


def test_an_unknown_name_is_one_clear_error():
    with pytest.raises(ValueError, match=r"^'nope' is not a start strategy; known: data, direct"):
        est.estimate(None, None, None, None, start="nope")
    with pytest.raises(ValueError, match=r"^'grid' is not a centre placement; known: incremental"):
        placements.centre_placement("grid")
    with pytest.raises(ValueError, match=r"^'newton' is not a step method; known: lm, gn$"):
        lsq.step_strategy("newton")
    with pytest.raises(ValueError, match=r"^'best' is not a screen score"):
        starts._screen_choice([], "best")
    with pytest.raises(ValueError, match=r"^'cubic' is not an LM acceleration"):
        lsq._registered_acceleration("cubic")


def test_a_start_from_a_given_layout_needs_one():
    inputs = est.StartInputs.from_config(EstimatorConfig(), 3, np.random.default_rng(0), None)
    with pytest.raises(ValueError, match="start 'weights_first' needs a given layout"):
        est.estimate(None, None, None, inputs, start="weights_first")


def test_the_flow_stage_takes_its_start_from_the_registry():
    """No comparison in ``stages/flow.py`` names a start strategy or a centre placement, and
    the shipped pool scenario's start is the registry's "data"."""
    names = set(est.START_STRATEGIES) | set(est.CENTRE_PLACEMENTS)
    tree = ast.parse((ROOT / "dtrepro" / "stages" / "flow.py").read_text())
    compared = {node.value for cmp in ast.walk(tree) if isinstance(cmp, ast.Compare)
                for node in ast.walk(cmp)
                if isinstance(node, ast.Constant) and isinstance(node.value, str)}
    assert not compared & names
    assert load_scenario("pool").flow.estimator.start_name == "data"
