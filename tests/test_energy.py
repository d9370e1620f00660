import numpy as np
import pytest

from dtrepro.config import EnergyConfig
from dtrepro.energy import (
    EnergyModel,
    bit_term_T_b,
    continuous_times,
    cumulative_energy,
    ledger_from_schedule,
    message_energy_J,
    thorp_absorption_db_per_km,
    thorp_attenuation,
    windowed_times,
)

PAPER = EnergyConfig()  # Table 1's readings, the config's defaults


def paper_model(**changes) -> EnergyModel:
    return EnergyModel.from_config(PAPER.model_copy(update=changes))


def test_thorp_known_value():
    assert thorp_absorption_db_per_km(10.0) == pytest.approx(1.18703, abs=5e-6)
    # hand-computed at 1 kHz: 0.11/2 + 44/4101 + 2.75e-4 + 0.003
    assert thorp_absorption_db_per_km(1.0) == pytest.approx(0.055 + 44 / 4101 + 2.75e-4 + 0.003)


def test_paper_energy_hand_computed():
    m, l = 256.0, 2.0
    # T_b read as the bit duration at Table 1's 10^3 bps (the default): 1e-3 s
    model = paper_model()
    assert model.T_b == 1e-3
    expected = 2 * m * 50e-9 + m * 1e-3 * 4.2 * 10 ** (-9.5) * 0.15 * np.exp(0.035 * l)
    assert message_energy_J(m, l, model) == pytest.approx(expected, rel=1e-12)
    assert expected == pytest.approx(2.56e-5 + 5.4686e-11, rel=1e-6)
    # the printed number as a factor: the path term 10^6 times larger
    model = paper_model(T_b_reading="factor")
    assert model.T_b == 1e3
    expected = 2 * m * 50e-9 + m * 1e3 * 4.2 * 10 ** (-9.5) * 0.15 * np.exp(0.035 * l)
    assert message_energy_J(m, l, model) == pytest.approx(expected, rel=1e-12)
    assert expected == pytest.approx(2.56e-5 + 5.4686e-5, rel=1e-3)


def test_bit_term_readings_and_one_source():
    assert bit_term_T_b(1000.0, "bit_duration") == 1e-3
    assert bit_term_T_b(1000.0, "factor") == 1000.0
    assert paper_model(bit_rate_bps=2000.0).T_b == 5e-4  # the rate is the one number
    with pytest.raises(ValueError):
        bit_term_T_b(1000.0, "rate")


def test_energy_grows_with_distance_and_bits():
    model = paper_model()
    e = message_energy_J(np.array([100, 200, 200]), np.array([1.0, 1.0, 5.0]), model)
    assert e[1] == pytest.approx(2 * e[0])
    assert e[2] > e[1]


def test_thorp_variant():
    model = paper_model(model="thorp", f_bar_kHz=10.0, spreading_k=1.5)
    a_lin = 10 ** (1.18703 / 10)
    assert thorp_attenuation(1000.0, 10.0, 1.5) == pytest.approx(1000.0**1.5 * a_lin, rel=1e-5)
    e = message_energy_J(8.0, 2.0, model)
    assert e == pytest.approx(
        16 * 50e-9 + 8 * 1e-3 * 4.2 * 10 ** (-9.5) * 0.15 * 2**1.5 * a_lin**0.002, rel=1e-5
    )
    with pytest.raises(ValueError):
        EnergyModel(**{**EnergyModel.from_config(PAPER).__dict__, "kind": "nope"})


def test_ledger_counts_and_ratio():
    model = paper_model()
    links = [(0, 1), (1, 2)]
    t_dt = windowed_times(20.0, 0.05, 5.0, 1.0)
    t_nodt = continuous_times(20.0, 0.05)
    assert t_dt.size == 4 * 20 and t_nodt.size == 400
    led_dt = ledger_from_schedule(t_dt, links, np.array([1.0, 2.0]), 256, model)
    led_no = ledger_from_schedule(t_nodt, links, np.array([1.0, 2.0]), 256, model)
    assert len(led_dt) == 2 * 2 * t_dt.size
    assert set(led_dt["src"]) == {1, 2, 3}
    ratio = led_no["energy_J"].sum() / led_dt["energy_J"].sum()
    assert ratio == pytest.approx(5.0)
    cum = cumulative_energy(led_dt, np.array([0.0, 10.0, 100.0]))
    assert cum[-1] == pytest.approx(led_dt["energy_J"].sum())
    assert cum[0] == pytest.approx(led_dt[led_dt["t"] <= 0]["energy_J"].sum())


def test_energy_metrics_of_both_no_twin_baselines():
    import pandas as pd

    from dtrepro.metrics import energy_metrics

    dt = pd.DataFrame({"energy_J": [1.0, 1.0]})
    nodt = pd.DataFrame({"energy_J": [1.0] * 10})
    model = pd.DataFrame({"energy_J": [1.5] * 10})
    m = energy_metrics({"dt": dt, "nodt": nodt, "nodt_model": model})
    assert m["energy.ratio_nodt_over_dt"] == 5.0
    assert m["energy.ratio_nodt_model_over_dt"] == 7.5
    assert m["energy.messages_nodt_model"] == 10 and m["energy.messages_dt"] == 2
    assert "energy.ratio_nodt_model_over_dt" not in energy_metrics({"dt": dt, "nodt": nodt})
