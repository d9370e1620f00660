"""Fixtures shared by the test modules."""

from __future__ import annotations

import pytest

from dtrepro.runner import stage_rng


class FlowStreams:
    """The part of :class:`dtrepro.runner.StageContext` the flow estimate reads when called
    outside the runner: the scenario and the flow stage's named random streams (the same
    streams as ``dtrepro estimate-flow``)."""

    def __init__(self, cfg) -> None:
        self.cfg = cfg

    def sub_rng(self, key: str):
        return stage_rng(self.cfg.seed, f"flow/{key}")


@pytest.fixture
def flow_context():
    """``flow_context(cfg)``: a :class:`FlowStreams` for the scenario ``cfg``."""
    return FlowStreams
