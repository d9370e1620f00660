"""The ``dt-literal`` closed-loop variant: dt with every controller / eq (9) reading switch at the
paper's value, and a learner's refusal recorded as its result."""

from types import SimpleNamespace

import numpy as np
import pytest

from dtrepro.config import load_scenario
from dtrepro.control import PolicyNotAdmissibleError
from dtrepro.readings import CONTROLLER_SECTIONS, READINGS, departures
from dtrepro.stages import simulate as sim_stage


@pytest.mark.parametrize("scenario", ["pool", "lake", "sea"])
def test_literal_config_sets_every_controller_switch_to_the_paper(scenario):
    cfg = load_scenario(scenario)
    literal = sim_stage.variant_config(cfg, "dt-literal")
    left = departures(literal.model_dump(mode="json"))
    assert not [p for p in left if p.split(".")[0] in CONTROLLER_SECTIONS], left
    # the other sections are the scenario's, untouched
    for section in ("flow", "sim", "safety", "matching", "energy", "vehicle"):
        assert getattr(literal, section) == getattr(cfg, section)
    assert sim_stage.variant_config(cfg, "dt") is cfg
    assert any(r.section in CONTROLLER_SECTIONS for r in READINGS)


def test_a_refused_literal_policy_is_the_variants_result_not_the_stages_failure(monkeypatch):
    cfg = load_scenario("pool")

    def refuse(vcfg, ctx, estimated, links, groups=("auv", "twin"), twin=None):
        raise PolicyNotAdmissibleError("AUV 2: rollout cost grows (test)")

    monkeypatch.setattr(sim_stage, "learn", refuse)
    ctx = SimpleNamespace(read_json=lambda stage, name: {"estimated": np.zeros((4, 5)).tolist()})
    links = np.array([[0, 1], [1, 2], [2, 3]])
    vcfg, setup, policies, summary = sim_stage.variant_knowledge(
        cfg, ctx, links, "dt-literal", {}
    )
    assert setup is None and policies is None
    assert summary["irl.admissible"] == 0 and "rollout cost grows" in summary["irl.refusal"]
    written = {}
    writer = SimpleNamespace(json=lambda name, doc: written.setdefault(name, doc))
    metrics = sim_stage._run_variant(
        vcfg, setup, policies, summary, "dt-literal", writer, None, None
    )
    assert metrics["irl.admissible"] == 0
    doc = written["metrics.json"]
    assert doc["variant_reading.control.policy.kind"] == "thrust"
    assert "swarm.final_error_max_m" not in doc  # nothing simulated, nothing claimed
    # under the scenario's own readings a refusal stays the stage's error
    with pytest.raises(PolicyNotAdmissibleError):
        sim_stage.variant_knowledge(cfg, ctx, links, "dt", {})
