"""Stage ``energy``: communication energy of the twin (eq 9 windows) vs no-twin exchange.

Inputs: ``topology/edges.csv`` (planned links). If ``sim/<variant>/ledger.csv`` exist (the
simulator's own transmissions), they are used; otherwise ledgers are built from the two schedules
over the planned links at the desired-formation distances.
Outputs: ``energy/ledger_dt.csv``, ``energy/ledger_nodt.csv``, ``energy/metrics.json``,
``energy/cumulative.csv`` and the Fig 4(b)/6(b)/8(b) analogue.
"""

from __future__ import annotations

import numpy as np

from dtrepro.config import Scenario
from dtrepro.energy import (
    EnergyModel,
    continuous_times,
    cumulative_energy,
    ledger_from_schedule,
    windowed_times,
)
from dtrepro.formation import formation_offsets
from dtrepro.runner import StageContext


def energy_model(cfg: Scenario) -> EnergyModel:
    e = cfg.energy
    return EnergyModel(
        E_elec_J_per_bit=e.E_elec_J_per_bit,
        T_b=e.T_b,
        C=e.C,
        H_m=e.H_m,
        P_f_per_m=e.P_f_per_m,
        kind=e.model,
        f_bar_kHz=e.f_bar_kHz,
        spreading_k=e.spreading_k,
    )


def run(cfg: Scenario, ctx: StageContext) -> None:
    import pandas as pd

    model = energy_model(cfg)
    sim_dir = ctx.scenario_dir / "sim"
    sources = {}
    ledgers = {}
    for variant, sim_variant in (("dt", "dt"), ("nodt", "no-dt")):
        path = sim_dir / sim_variant / "ledger.csv"
        if path.is_file():
            ledgers[variant] = pd.read_csv(path)
            sources[variant] = f"sim/{sim_variant}/ledger.csv"
    if len(ledgers) < 2:
        edges = pd.read_csv(ctx.input_path("topology", "edges.csv"))
        links = list(zip(edges["i"].astype(int), edges["j"].astype(int), strict=False))
        rel = formation_offsets(cfg.swarm.ring_offsets_m)
        dist = np.array([np.linalg.norm(rel[j] - rel[i]) for i, j in links])
        horizon, dt = cfg.sim.horizon_s, cfg.sim.dt_s
        t_dt = windowed_times(horizon, dt, cfg.comm.window_T_w_s, cfg.comm.sync_s)
        t_no = continuous_times(horizon, dt)
        bits = cfg.comm.message_bits
        ledgers = {
            "dt": ledger_from_schedule(t_dt, links, dist, bits, model),
            "nodt": ledger_from_schedule(t_no, links, dist, bits, model),
        }
        sources = {"dt": "schedule (eq 9 windows)", "nodt": "schedule (every control step)"}
    for variant, frame in ledgers.items():
        ctx.writer.csv(f"ledger_{variant}.csv", frame)
    times = np.linspace(0.0, cfg.sim.horizon_s, 301)
    cum = pd.DataFrame(
        {"t": times, **{f"{v}_J": cumulative_energy(f, times) for v, f in ledgers.items()}}
    )
    ctx.writer.csv("cumulative.csv", cum)
    e_dt = float(ledgers["dt"]["energy_J"].sum())
    e_no = float(ledgers["nodt"]["energy_J"].sum())
    ctx.writer.json(
        "metrics.json",
        {
            "energy.dt_J": e_dt,
            "energy.nodt_J": e_no,
            "energy.ratio_nodt_over_dt": e_no / e_dt if e_dt > 0 else float("inf"),
            "energy.messages_dt": int(len(ledgers["dt"])),
            "energy.messages_nodt": int(len(ledgers["nodt"])),
        },
    )
    ctx.writer.json("sources.json", {"model": cfg.energy.model, **sources})
    from dtrepro.figures import energy_fig

    energy_fig.render(ctx.writer.directory, ctx.writer, cfg.name)
