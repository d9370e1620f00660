"""Stage ``sim``: the closed loop (eq 9-20) for the variants dt, dt-literal, no-dt, no-dt-model,
no-matching, matching.

``dt-literal`` is ``dt`` with every controller and eq (9) reading switch at the paper's value
(:func:`variant_config`; thrust-level IRL, eq (10)'s barrier, the virtual twin's position in
eq 9), on dt's random streams: where a scenario keeps an easier reading, its thresholds say what
the paper's reading reaches. When its learned policy fails the admissibility test, that refusal
is its result (``irl.admissible`` 0 in its ``metrics.json``, no closed-loop run).

The two baselines without the twin exchange measured positions at every control step:
``no-dt`` is the paper's ("eliminate the DT models", refs 8-15): the vehicle's nominal parameters
(the twins' prior Ξ^DT, never matched), no flow estimate (zero current) and policies learned by
the same IRL (:meth:`dtrepro.control.PolicyInput.learn`) on that nominal model without current
(:func:`nominal_knowledge`); ``no-dt-model`` keeps the method's controller and model knowledge
(Ξ^DT prior, the estimated flow, the twin-learned policies) and only replaces the twin by
real-time exchange.

Inputs: ``flow/alpha.json`` (the estimated field, the twins' and controllers' flow) and
``topology/edges.csv`` (the neighbour sets N_i). Outputs per variant in ``sim/<variant>/``:
``trajectories.csv``, ``obstacles.csv``, ``ledger.csv``, ``irl_history.csv``, ``weights.json``,
``matching_history.csv`` (twins only), ``metrics.json``; ``sim/metrics.json`` the cross-variant
ratios. Each variant is reported to the runner as it is written, which then draws the figures of
Fig 2(f)-(k), 4(a), 4(c)-(f) (and the lake / sea analogues) from it.
"""

from __future__ import annotations

import json
import time
from dataclasses import replace

import numpy as np

from dtrepro.barriers import PairTrackSettings
from dtrepro.config import Scenario, validate_scenario
from dtrepro.config.swarm import TwinOwnPosition
from dtrepro.context import StageContext
from dtrepro.control import (
    BarrierSettings,
    Policy,
    PolicyInput,
    PolicyNotAdmissibleError,
    policy_input_from_config,
    rejection_from_config,
)
from dtrepro.dynamics import STATE_NAMES
from dtrepro.exchange import sync_part_s
from dtrepro.flow import RBFField
from dtrepro.formation import desired_positions
from dtrepro.metrics import simulation_metrics, thrust_saturation_fraction
from dtrepro.readings import CONTROLLER_SECTIONS, at_paper_reading, reading_values
from dtrepro.simulate import (
    VARIANTS,
    MassChange,
    Obstacles,
    SensorNoise,
    SimResult,
    SimSetup,
    simulate,
)
from dtrepro.stages import SIM_VARIANTS, common
from dtrepro.stages.energy import energy_model
from dtrepro.twin import MatchingSettings

ALL_VARIANTS = SIM_VARIANTS
# the order the variants are simulated in (results do not depend on it: every variant has its own
# random stream); with worker processes the last one runs in a worker from the start, and the
# matching run before no-matching lets its φ figure be drawn while no-matching runs
SIMULATION_ORDER = (
    "dt", "dt-literal", "matching", "no-matching", "no-dt-model", "no-dt-rejection", "no-dt"
)
#: a variant's plant / sensor random stream (``plant/<name>``): no-dt-model is the variant that was
#: called no-dt before the paper's baseline was added, and keeps its stream (its numbers)
#: dt-literal shares dt's stream, so the two differ only in their readings
#: no-dt-rejection shares no-dt's stream, so the two differ only in the disturbance rejection
PLANT_STREAM = {
    "no-dt-model": "no-dt",
    "no-dt": "no-dt-nominal",
    "no-dt-rejection": "no-dt-nominal",
    "dt-literal": "dt",
}


def read_estimated_flow(ctx: StageContext) -> RBFField:
    data = ctx.read_json("flow", "alpha.json")
    return RBFField(np.asarray(data["estimated"], dtype=float))


def twin_theta(cfg: Scenario, ctx: StageContext) -> np.ndarray:
    """The twins' Ξ^DT (N, nθ): the prior (:func:`common.twin_theta`), or with
    ``flow.estimator.twin_parameters: estimated`` the parameters the flow stage estimated with
    α from the survey (``flow/alpha.json``, key ``twin``)."""
    if cfg.flow.estimator.twin_parameters != "estimated":
        return common.twin_theta(cfg)
    data = ctx.read_json("flow", "alpha.json")
    if "twin" not in data:
        raise FileNotFoundError("flow/alpha.json has no estimated twin: rerun the 'flow' stage "
                                "with flow.estimator.twin_parameters: estimated")
    return np.asarray(data["twin"]["theta"], dtype=float)


def read_links(ctx: StageContext) -> np.ndarray:
    import csv

    with ctx.input_path("topology", "edges.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    return np.array([[int(r["i"]), int(r["j"])] for r in rows], dtype=int).reshape(-1, 2)


def build_setup(
    cfg: Scenario,
    links: np.ndarray,
    estimated: RBFField,
    policy_auv: Policy,
    policy_twin: Policy,
    twin: np.ndarray | None = None,
) -> SimSetup:
    n = cfg.swarm.n_auv
    adjacency = np.zeros((n, n), dtype=bool)
    adjacency[links[:, 0], links[:, 1]] = True
    adjacency[links[:, 1], links[:, 0]] = True
    return SimSetup(
        dt_s=cfg.sim.dt_s,
        horizon_s=cfg.sim.horizon_s,
        start_states=common.start_states(cfg),
        plant_theta=common.plant_theta(cfg),
        twin_theta=common.twin_theta(cfg) if twin is None else twin,
        true_flow=common.true_field(cfg),
        estimated_flow=estimated,
        estimated_alpha=np.asarray(estimated.alpha),
        geometry=common.geometry(cfg, adjacency),
        links=links,
        barrier=BarrierSettings.from_config(cfg.control, cfg.safety),
        pair_tracks=PairTrackSettings.from_config(cfg.control, cfg.sensors),
        obstacles=Obstacles.from_config(cfg.obstacles),
        sensing_radius_m=cfg.safety.sensing_radius_m,
        noise=SensorNoise.from_config(cfg.sensors),
        thrust_limits=np.asarray(cfg.vehicle.thrust_limits, dtype=float),
        window_s=cfg.comm.window_T_w_s,
        sync_s=sync_part_s(
            cfg.comm.channel, n, cfg.comm.message_bits, cfg.energy.bit_rate_bps, cfg.comm.sync_s
        ),
        message_bits=cfg.comm.message_bits,
        energy=energy_model(cfg),
        max_error_m=cfg.control.policy.max_error_m,
        twin_sync_gain=cfg.matching.twin_sync_gain,
        matching=MatchingSettings.from_config(cfg.matching),
        change=MassChange.from_config(cfg.change, cfg.swarm),
        policy_auv=policy_auv,
        policy_twin=policy_twin,
        policy_input=policy_input(cfg),
        own_position=cfg.comm.own_position.kind,
        own_twin_input=own_twin_input(cfg),
        rejection=rejection_from_config(cfg.control.rejection, cfg.sim.dt_s, n),
        channel=cfg.comm.channel,
        sync=cfg.comm.sync,
        bit_rate_bps=cfg.energy.bit_rate_bps,
    )


def own_twin_input(cfg: Scenario) -> str:
    """What AUV i's on-board copy of its own twin integrates (``comm.own_position.twin_input``);
    under ``own_position.kind: measured`` the copy still runs but its position is never used, and
    it integrates the schema's default input."""
    own = cfg.comm.own_position
    return own.twin_input if own.kind == "twin" else TwinOwnPosition().twin_input


def policy_input(cfg: Scenario) -> PolicyInput:
    """The scenario's policy input (``control.policy.kind``) with its IRL settings."""
    limits = np.asarray(cfg.vehicle.thrust_limits, dtype=float)
    return policy_input_from_config(cfg.control, cfg.sim.dt_s, limits)


def learn(
    cfg: Scenario,
    ctx: StageContext,
    estimated: RBFField,
    links: np.ndarray,
    groups: tuple[str, ...] = ("auv", "twin"),
    twin: np.ndarray | None = None,
):
    """Learn the AUVs' (τ*) and the twins' (τ̂*) policies by IRL in the twin model (eq 11-17),
    one per name in ``groups`` (each its own random stream ``irl/<group>``), in the flow
    ``estimated``, with the twins' parameters ``twin`` (default: the prior Ξ^DT)."""
    n = cfg.swarm.n_auv
    adjacency = np.zeros((n, n), dtype=bool)
    adjacency[links[:, 0], links[:, 1]] = True
    adjacency[links[:, 1], links[:, 0]] = True
    geo = common.geometry(cfg, adjacency)
    anchor = desired_positions(cfg.swarm.target_m, cfg.swarm.ring_offsets_m)
    irl_input = policy_input(cfg)
    twin = common.twin_theta(cfg) if twin is None else twin
    policies = {}
    for group in groups:
        policies[group] = irl_input.learn(
            geo.q,
            twin,
            np.asarray(estimated.alpha),
            ctx.sub_rng(f"irl/{group}"),
            anchor,
            geo.desired_yaw_rad,
        )
    return geo, policies


def nominal_knowledge(cfg: Scenario, ctx: StageContext, links: np.ndarray):
    """The paper's no-DT baseline's knowledge: the set-up and policies without any twin.

    The vehicles' nominal (datasheet) parameters are the twins' prior Ξ^DT (never matched); there
    is no flow estimate (the controllers' flow is :func:`~dtrepro.stages.common.zero_current`,
    which reads nothing of the truth); the policies are learned by
    :meth:`dtrepro.control.PolicyInput.learn` on that nominal model without current (random stream
    ``irl/nominal``). Returns
    ``(setup, policies, summary)``.
    """
    no_current = common.zero_current()
    geo, policies = learn(cfg, ctx, no_current, links, groups=("nominal",))
    policy = policies["nominal"]
    setup = build_setup(cfg, links, no_current, policy, policy)
    return setup, policies, policy_summary(cfg, geo, policies)


def policy_summary(cfg: Scenario, geo, policies: dict[str, Policy]) -> dict:
    """IRL convergence (both policy inputs) and the policy input's own checks
    (:meth:`dtrepro.control.PolicyInput.summary`: for the acceleration policy the learned gains
    against the closed-form Riccati solution; for the thrust policy the data matrix's condition
    number, the learned V(X₀) against the closed-loop cost measured by rollout on the twin and
    the admissibility retries)."""
    iters = np.concatenate([p.iterations for p in policies.values()])
    conv = np.concatenate([p.converged for p in policies.values()])
    t1 = np.concatenate([p.table1_iteration for p in policies.values()])
    out = {
        "irl.iterations": int(iters.max()),
        "irl.converged": int(bool(conv.all())),
        "irl.table1_met": int(bool((t1 >= 0).all())),
        "irl.table1_iteration_max": int(t1.max()),
        # None (null: a threshold on it fails) when a vehicle never met the rule
        "irl.iterations_to_table1": int(t1.max()) + 1 if (t1 >= 0).all() else None,
    }
    out.update(policy_input(cfg).summary(policies, geo.q))
    return out


def trajectories_frame(res: SimResult) -> dict[str, np.ndarray]:
    k1, n, _ = res.x.shape
    t = np.repeat(res.t, n)
    auv = np.tile(np.arange(1, n + 1), k1)
    cols = {"t": t, "auv": auv}
    for k, name in enumerate(STATE_NAMES):
        cols[name] = res.x[:, :, k].reshape(-1)
    tau = np.concatenate([res.tau, res.tau[-1:]], axis=0)
    for k, name in enumerate(("tau_u", "tau_v", "tau_w", "tau_r")):
        cols[name] = tau[:, :, k].reshape(-1)
    if res.x_twin is not None:
        for k, name in enumerate(("x", "y", "z", "psi")):
            cols[f"{name}_twin"] = res.x_twin[:, :, k].reshape(-1)
    for k, name in enumerate(("x", "y", "z")):
        cols[f"{name}_desired_offset"] = res.offsets_m[:, :, k].reshape(-1)
    return cols


def obstacles_frame(res: SimResult) -> dict[str, np.ndarray]:
    k1, m, _ = res.obstacles_base_m.shape
    return {
        "t": np.repeat(res.t, m),
        "obstacle": np.tile(np.arange(1, m + 1), k1),
        "x": res.obstacles_base_m[:, :, 0].reshape(-1),
        "y": res.obstacles_base_m[:, :, 1].reshape(-1),
        "z": res.obstacles_base_m[:, :, 2].reshape(-1),
        "height_m": np.tile(res.obstacles_height_m, k1),
        "radius_m": np.tile(res.obstacles_radius_m, k1),
    }


def ledger_frame(res: SimResult) -> dict[str, np.ndarray]:
    return {
        "t": res.ledger_t,
        "src": res.ledger_src + 1,
        "dst": res.ledger_dst + 1,
        "bits": res.ledger_bits,
        "distance_m": res.ledger_distance_m,
        "energy_J": res.ledger_energy_J,
        **(
            {}
            if res.ledger_delivered is None
            else {
                "delivered": res.ledger_delivered,
                "delay_s": res.ledger_delay_s,
                "stale": res.ledger_stale,
            }
        ),
    }


def matching_frame(res: SimResult) -> dict[str, np.ndarray]:
    w, n = res.matching_mass_kg.shape
    return {
        "t": np.repeat(res.matching_t, n),
        "auv": np.tile(np.arange(1, n + 1), w),
        "mass_kg": res.matching_mass_kg.reshape(-1),
        "true_mass_kg": res.matching_true_mass_kg.reshape(-1),
        "drag_factor": res.matching_drag_factor.reshape(-1),
        "iterations": res.matching_iterations.reshape(-1),
        "converged": res.matching_converged.reshape(-1).astype(int),
        "change_detected": res.matching_change_detected.reshape(-1).astype(int),
    }


def irl_history_frame(policies: dict[str, Policy]) -> list[dict]:
    rows = []
    for group, pol in policies.items():
        for i, hist in enumerate(pol.history):
            for rec in hist:
                rows.append(
                    {
                        "group": group,
                        "auv": i + 1,
                        "iteration": rec.iteration,
                        "value_weight_change": rec.value_weight_change,
                        "policy_weight_change": rec.policy_weight_change,
                        "relative_residual": rec.relative_residual,
                        "rank": rec.rank,
                        "condition_number": rec.condition_number,
                        "table1_met": int(rec.table1_met),
                    }
                )
    return rows


def weights_doc(policies: dict[str, Policy], irl_input: PolicyInput) -> dict:
    """``weights.json``: the bases of the policy input and every group's learned weights."""
    return {
        "basis": irl_input.basis_doc,
        **{
            group: {
                "policy_weights": pol.policy_weights.tolist(),
                "value_weights": pol.value_weights.tolist(),
                "iterations": pol.iterations.tolist(),
                "converged": pol.converged.tolist(),
                "table1_iteration": pol.table1_iteration.tolist(),
            }
            for group, pol in policies.items()
        },
    }


def comparison_metrics(sim_dir) -> dict:
    """Cross-variant numbers from the variants' metrics files on disk (matching vs no matching)."""
    out = {}
    files = {v: sim_dir / v / "metrics.json" for v in ("matching", "no-matching")}
    if all(f.is_file() for f in files.values()):
        m = {v: json.loads(f.read_text()) for v, f in files.items()}
        key = "twin.final_matching_error_max_m"
        out["matching.error_ratio_nomatch_over_match"] = m["no-matching"][key] / max(
            m["matching"][key], 1e-12
        )
        key = "swarm.final_error_max_m"
        out["matching.swarm_error_ratio_nomatch_over_match"] = m["no-matching"][key] / max(
            m["matching"][key], 1e-12
        )
    return out


def variant_config(cfg: Scenario, variant_name: str) -> Scenario:
    """The config a variant runs under: the scenario's, or for a ``readings="paper"`` variant
    (``dt-literal``) the scenario with every controller and eq (9) reading switch at the paper's
    value (:func:`dtrepro.readings.at_paper_reading`)."""
    if VARIANTS[variant_name].readings == "scenario":
        return cfg
    data = at_paper_reading(cfg.model_dump(mode="json"), CONTROLLER_SECTIONS)
    return validate_scenario(data)


def variant_knowledge(cfg: Scenario, ctx: StageContext, links: np.ndarray, name: str, cache: dict):
    """``(cfg, setup, policies, summary)`` of variant ``name``, shared by the variants with the
    same knowledge and readings (``cache``). A learned policy that fails its admissibility test
    under a variant's paper reading is that variant's result (``setup`` None, the refusal in
    ``summary``), not the stage's failure; under the scenario's own readings it raises."""
    variant = VARIANTS[name]
    key = knowledge_key(name)
    if key in cache:
        return cache[key]
    vcfg = variant_config(cfg, name)
    if variant.knowledge == "nominal":
        cache[key] = (vcfg, *nominal_knowledge(vcfg, ctx, links))
        return cache[key]
    estimated = read_estimated_flow(ctx)
    twin = twin_theta(vcfg, ctx)
    try:
        geo, policies = learn(vcfg, ctx, estimated, links, twin=twin)
    except PolicyNotAdmissibleError as exc:
        if variant.readings == "scenario":
            raise
        cache[key] = (vcfg, None, None, {"irl.admissible": 0, "irl.refusal": str(exc)})
        return cache[key]
    setup = build_setup(vcfg, links, estimated, policies["auv"], policies["twin"], twin)
    summary = policy_summary(vcfg, geo, policies)
    if variant.readings != "scenario":
        summary = {"irl.admissible": 1, **summary}
    cache[key] = (vcfg, setup, policies, summary)
    return cache[key]


def run(cfg: Scenario, ctx: StageContext, variants: tuple[str, ...] = ALL_VARIANTS) -> dict:
    """Simulate ``variants`` and write their artifacts, reporting each variant as it is written
    (:meth:`~dtrepro.context.StageContext.artifacts_done`: the runner then draws its figures).

    With worker processes (``ctx.parallel``) the variants are grouped by the knowledge they
    share (:func:`knowledge_key`: the twin's, the twin's under the paper's readings, the nominal
    one); every group but the twin's learns its policies and simulates in a worker while this
    process learns and runs the twin's. Every variant draws from its own random stream and every
    learner from its own, so the numbers do not depend on where or when they ran.
    """
    root = ctx.writer.directory
    order = sorted(variants, key=SIMULATION_ORDER.index)
    results = {}
    links = read_links(ctx)
    groups: dict[tuple[str, str], list[str]] = {}
    for name in order:
        groups.setdefault(knowledge_key(name), []).append(name)
    offloaded = []
    if ctx.parallel and len(groups) > 1:
        local = ("twin", "scenario") if ("twin", "scenario") in groups else next(iter(groups))
        worker_ctx = replace(ctx, scheduler=None, progress=None)
        for key, names in groups.items():
            if key == local:
                continue
            writers = {n: replace(ctx.writer, directory=root / n, written={}) for n in names}
            rngs = {n: ctx.sub_rng(f"plant/{PLANT_STREAM.get(n, n)}") for n in names}
            future = ctx.offload(_group_in_worker, cfg, worker_ctx, links, names, writers, rngs)
            offloaded.append((names, future))
            order = [n for n in order if n not in names]
    cache: dict = {}
    for name in order:
        knowledge = variant_knowledge(cfg, ctx, links, name, cache)
        writer = replace(ctx.writer, directory=root / name, written={})
        rng = ctx.sub_rng(f"plant/{PLANT_STREAM.get(name, name)}")
        results[name] = _run_variant(*knowledge, name, writer, rng, ctx.progress)
        ctx.writer.written.update(writer.written)
        ctx.artifacts_done(name)
    for names, future in offloaded:
        done = future.result()
        for name in names:
            results[name], written = done[name]
            ctx.writer.written.update(written)
            ctx.artifacts_done(name)
    comparison = comparison_metrics(root)
    if comparison:
        ctx.writer.json("metrics.json", comparison)
    return {name: results[name] for name in variants}


def knowledge_key(name: str) -> tuple[str, str]:
    """What variant ``name`` shares its learned policies and set-up with: (knowledge, readings)."""
    variant = VARIANTS[name]
    return variant.knowledge, variant.readings


def _group_in_worker(cfg, ctx, links, names, writers, rngs) -> dict[str, tuple[dict, dict]]:
    """Learn the knowledge ``names`` share and simulate each in a worker process, writing their
    artifacts there (``writers[name]``: a fresh copy of the stage's writer for ``sim/<name>/``);
    ``{name: (metrics, files written)}``."""
    cache: dict = {}
    out = {}
    for name in names:
        knowledge = variant_knowledge(cfg, ctx, links, name, cache)
        metrics = _run_variant(*knowledge, name, writers[name], rngs[name], None)
        out[name] = (metrics, writers[name].written)
    return out


#: the paper's words on a variant, reported beside its metrics (no threshold)
PAPER_CLAIM = {
    "no-dt": "conventional approaches (no DT models, refs 8-15) accomplish swarm control, but "
    "they incur higher energy consumption (Fig 4(a)-(b), 6(a)-(b), 8(a)-(b))",
    "no-dt-rejection": "conventional approaches (no DT models, refs 8-15) accomplish swarm "
    "control, but they incur higher energy consumption (here with disturbance rejection)",
}


def _variant_labels(variant, cfg: Scenario) -> dict:
    """What a variant's metrics say about the variant itself; a paper-reading variant records the
    controller readings it ran under (the runner records the scenario's)."""
    out = {"sim.variant_twins": int(variant.twins), "sim.variant_knowledge": variant.knowledge}
    if variant.readings != "scenario":
        dump = cfg.model_dump(mode="json")
        values = reading_values(dump, CONTROLLER_SECTIONS)
        out.update({f"variant_reading.{k}": v for k, v in values.items()})
    return out


def _run_variant(cfg, setup, policies, summary, name, writer, rng, progress) -> dict:
    """Simulate variant ``name`` and write its artifacts into ``writer.directory`` (only its
    ``metrics.json``, the learner's refusal, when its policy was not admissible: ``setup`` None)."""
    variant = VARIANTS[name]
    if setup is None:
        writer.json("metrics.json", {**summary, **_variant_labels(variant, cfg)})
        return dict(summary)
    handle = (
        progress(f"{cfg.name} {name}", int(round(cfg.sim.horizon_s / cfg.sim.dt_s)))
        if progress
        else None
    )
    t0 = time.perf_counter()
    try:
        res = simulate(setup, variant, rng, handle)
    finally:
        if handle is not None:
            handle.close()
    seconds = time.perf_counter() - t0
    metrics = simulation_metrics(res, cfg.safety.safe_distance_rho_m, summary)
    metrics.update(_variant_labels(variant, cfg))
    if name in PAPER_CLAIM:
        metrics["paper.claim"] = PAPER_CLAIM[name]
    metrics["control.thrust_saturation_fraction"] = thrust_saturation_fraction(
        res, setup.thrust_limits
    )
    writer.csv("trajectories.csv", trajectories_frame(res))
    writer.csv("obstacles.csv", obstacles_frame(res))
    writer.csv("ledger.csv", ledger_frame(res))
    writer.csv("irl_history.csv", irl_history_frame(policies))
    writer.json("weights.json", weights_doc(policies, setup.policy_input))
    if res.matching_t.size:
        writer.csv("matching_history.csv", matching_frame(res))
    writer.json("metrics.json", metrics)
    writer.json("timing.json", {"simulate_s": seconds})
    return metrics
