"""Pipeline performance figures for docs/benchmarks.md.

Run: ``.venv/bin/python bench/bench_pipeline.py`` (prints a markdown table).

* wall time of each stage of the pool scenario (fresh output directory, one process);
* closed-loop throughput in vehicle-steps per second (plant + twins) for the pool swarm (N = 4)
  and a generated N = 64 formation (8 × 8 grid, nearest-neighbour links), dt variant, after a
  short warm-up run (the compiled CasADi functions are built once per machine and cached on disk;
  loading them is part of the warm-up).
"""

from __future__ import annotations

import tempfile
import time
from functools import partial
from pathlib import Path

import numpy as np

from dtrepro import runner
from dtrepro.config import load_scenario
from dtrepro.control import AccelerationInput, SwarmGeometry, learn_policies
from dtrepro.dynamics import bluerov2_heavy, stack_theta
from dtrepro.flow import RBFField
from dtrepro.simulate import VARIANTS, Obstacles, SimSetup, simulate
from dtrepro.stages import STAGES, common
from dtrepro.stages import simulate as sim_stage


def stage_times() -> list[tuple[str, float]]:
    cfg = load_scenario("pool")
    rows = []
    with tempfile.TemporaryDirectory() as out:
        for stage in ("flow", "topology"):
            t0 = time.perf_counter()
            runner.run_stage(stage, STAGES[stage], cfg, Path(out))
            rows.append((f"pool {stage}", time.perf_counter() - t0))
        t0 = time.perf_counter()
        runner.run_stage("sim", partial(sim_stage.run, variants=("dt", "no-dt")), cfg, Path(out))
        rows.append(
            (
                "pool simulate --variant dt,no-dt (incl. IRL learning, files, figures)",
                time.perf_counter() - t0,
            )
        )
        t0 = time.perf_counter()
        runner.run_stage("sim", sim_stage.run, cfg, Path(out))
        rows.append(("pool simulate --variant all", time.perf_counter() - t0))
        t0 = time.perf_counter()
        runner.run_stage("energy", STAGES["energy"], cfg, Path(out))
        rows.append(("pool energy", time.perf_counter() - t0))
    return rows


def grid_setup(n_side: int, horizon_s: float) -> tuple[SimSetup, int]:
    """A generated N = n_side² formation in the pool scenario's world."""
    cfg = load_scenario("pool")
    n = n_side * n_side
    spacing = 1.0
    gx, gy = np.meshgrid(np.arange(n_side), np.arange(n_side), indexing="ij")
    offsets = np.stack([gx.ravel() * spacing, gy.ravel() * spacing, np.zeros(n)], axis=1)
    offsets -= offsets[0]
    dist = np.linalg.norm(offsets[:, None] - offsets[None], axis=-1)
    adjacency = (dist > 0) & (dist <= spacing * 1.01)
    links = np.argwhere(np.triu(adjacency))
    beta = np.zeros(n)
    beta[0] = 1.0
    target = np.array([-3.0, 2.0, -0.8])
    geo = SwarmGeometry(offsets, adjacency, target, beta, 0.5, np.pi / 2)
    theta = stack_theta([bluerov2_heavy().with_neutral_buoyancy()] * n)
    estimated = RBFField(common.true_field(cfg).alpha * 0.9)
    limits = np.asarray(cfg.vehicle.thrust_limits, dtype=float)
    irl_input = AccelerationInput.from_config(cfg.control, cfg.sim.dt_s, limits)
    pol = learn_policies(
        geo.q,
        theta,
        np.asarray(estimated.alpha),
        irl_input,
        np.random.default_rng(0),
        target + offsets,
        np.pi / 2,
    )
    starts = np.zeros((n, 8))
    starts[:, :3] = target + offsets + np.array([0.0, -1.0, 0.0])
    starts[:, 3] = np.pi / 2
    k4 = np.array([(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)])
    base = sim_stage.build_setup(cfg, k4, estimated, pol, pol)
    fields = dict(base.__dict__)
    fields.update(
        start_states=starts,
        plant_theta=theta,
        twin_theta=theta.copy(),
        geometry=geo,
        links=links,
        horizon_s=horizon_s,
        change=None,
        policy_input=irl_input,
        obstacles=Obstacles(np.zeros((0, 3)), np.zeros(0), np.zeros(0), np.zeros(0, bool), None),
    )
    return SimSetup(**fields), n


def throughput(n_side: int, horizon_s: float, variant: str) -> tuple[int, float, float]:
    setup, n = grid_setup(n_side, horizon_s)
    steps = int(round(horizon_s / setup.dt_s))
    # warm-up: builds (or loads from the disk cache) the compiled step and replay functions
    warm = SimSetup(**{**setup.__dict__, "horizon_s": 2.0 * setup.window_s})
    simulate(warm, VARIANTS[variant], np.random.default_rng(0))
    t0 = time.perf_counter()
    simulate(setup, VARIANTS[variant], np.random.default_rng(0))
    seconds = time.perf_counter() - t0
    vehicles = 2 * n if VARIANTS[variant].twins else n
    return n, seconds, vehicles * steps / seconds


def main() -> None:
    print("| what | seconds |")
    print("|---|---|")
    for name, sec in stage_times():
        print(f"| {name} | {sec:.2f} |")
    print()
    print("| swarm | variant | simulated s | wall s | vehicle-steps/s (plants + twins) |")
    print("|---|---|---|---|---|")
    cfg = load_scenario("pool")
    with tempfile.TemporaryDirectory() as out:
        for stage in ("flow", "topology"):
            runner.run_stage(stage, STAGES[stage], cfg, Path(out))
    for n_side, horizon in ((2, 60.0), (8, 20.0)):
        for variant in ("dt", "no-dt"):
            n, sec, rate = throughput(n_side, horizon, variant)
            print(f"| N = {n} | {variant} | {horizon:.0f} | {sec:.2f} | {rate:,.0f} |")


if __name__ == "__main__":
    main()
