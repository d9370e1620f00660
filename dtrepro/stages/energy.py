"""Stage ``energy``: communication energy of the twin (eq 9 windows) vs the no-twin baselines.

Inputs: ``sim/dt/ledger.csv``, ``sim/no-dt/ledger.csv`` (the paper's baseline without DT models)
and ``sim/no-dt-model/ledger.csv`` (the method's controller and model, real-time exchange): the
simulator's own transmissions (declared in :data:`dtrepro.stages.SPECS`: the runner refuses to
run this stage when they are missing or were simulated from another config or seed; no other
method is substituted). Outputs: ``energy/ledger_dt.csv``, ``energy/ledger_nodt.csv``,
``energy/ledger_nodt_model.csv``, ``energy/metrics.json`` (:func:`dtrepro.metrics.energy_metrics`),
``energy/cumulative.csv``, ``energy/sources.json``, and ``energy/rejection/metrics.json`` (the
ratio of ``sim/no-dt-rejection/ledger.csv``, the baseline with disturbance rejection, to dt's);
the runner draws the Fig 4(b)/6(b)/8(b)
analogue from them.
"""

from __future__ import annotations

import numpy as np

from dtrepro.config import Scenario
from dtrepro.context import StageContext
from dtrepro.energy import EnergyModel, cumulative_energy
from dtrepro.metrics import energy_metrics

SIM_LEDGERS = {"dt": "dt", "nodt": "no-dt", "nodt_model": "no-dt-model"}  # name -> sim variant
#: the conventional baseline that does the job (disturbance rejection): its ratio to dt is
#: written to ``energy/rejection/metrics.json`` (a file of its own: the others keep their bytes)
REJECTION_LEDGER = "no-dt-rejection"


def energy_model(cfg: Scenario) -> EnergyModel:
    """E_total's constants from ``cfg.energy`` (:meth:`EnergyModel.from_config`)."""
    return EnergyModel.from_config(cfg.energy)


def run(cfg: Scenario, ctx: StageContext) -> None:
    import pandas as pd

    ledgers = {
        variant: pd.read_csv(ctx.input_path("sim", f"{sim_variant}/ledger.csv"))
        for variant, sim_variant in SIM_LEDGERS.items()
    }
    sources = {variant: f"sim/{sim_variant}/ledger.csv" for variant, sim_variant in
               SIM_LEDGERS.items()}
    for variant, frame in ledgers.items():
        ctx.writer.csv(f"ledger_{variant}.csv", frame)
    times = np.linspace(0.0, cfg.sim.horizon_s, 301)
    cum = pd.DataFrame(
        {"t": times, **{f"{v}_J": cumulative_energy(f, times) for v, f in ledgers.items()}}
    )
    ctx.writer.csv("cumulative.csv", cum)
    metrics = {
        **energy_metrics(ledgers),
        "energy.T_b": energy_model(cfg).T_b,
    }
    ctx.writer.json("metrics.json", metrics)
    ctx.writer.json("sources.json", {"model": cfg.energy.model, **sources})
    rejecting = pd.read_csv(ctx.input_path("sim", f"{REJECTION_LEDGER}/ledger.csv"))
    claim = energy_metrics({"dt": ledgers["dt"], "nodt_rejection": rejecting})
    ctx.writer.json("rejection/metrics.json", {
        key: claim[key] for key in
        ("energy.nodt_rejection_J", "energy.ratio_nodt_rejection_over_dt",
         "energy.messages_nodt_rejection")
    })
