"""The reading-switch registry names real config keys, and the paper's value is a valid value."""

import pytest

from dtrepro import readings
from dtrepro.config import ConfigError, load_scenario


def _gated(switch) -> list[str]:
    """``--set`` overrides putting ``switch`` at the paper's value, with the ``kind`` switches of
    the sections it lives in at theirs first (``control.policy.table1_norm`` exists only under
    ``control.policy.kind: thrust``)."""
    gates = [r for r in readings.READINGS if r.path.endswith(".kind") and r is not switch
             and switch.path.startswith(r.path.removesuffix("kind"))]
    return [f"{r.path}={r.paper}" for r in (*gates, switch)]


@pytest.mark.parametrize("switch", readings.READINGS, ids=lambda r: r.path)
def test_each_switch_is_a_config_key_accepting_the_paper_value(switch):
    cfg = load_scenario("pool", overrides=_gated(switch))
    assert readings.reading_values(cfg.model_dump())[switch.path] == switch.paper
    assert switch.path not in readings.departures(cfg.model_dump())


def test_departures_name_every_switch_set_away_from_the_paper():
    cfg = load_scenario("pool", overrides=["comm.own_position.kind=measured"])
    assert readings.departures(cfg.model_dump())["comm.own_position.kind"] == ("measured", "twin")


def test_reading_values_filter_by_section():
    cfg = load_scenario("pool")
    assert set(readings.reading_values(cfg.model_dump(), ("comm",))) == {
        "comm.own_position.kind",
        "comm.own_position.twin_input",
    }


def test_a_misspelt_switch_value_is_refused():
    with pytest.raises(ConfigError):
        load_scenario("pool", overrides=["comm.own_position.kind=twins"])
