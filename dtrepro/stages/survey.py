"""Stage ``survey``: the swarm's own first windows as survey data (``flow.survey.source: swarm``).

Inputs: ``topology/edges.csv`` (the planned links N_i). The learned swarm (eq 10-17, the planned
topology, exchange at every step) runs for ``flow.survey.duration_s`` with no knowledge of the
current (the controllers' flow is the configured layout with ω = 0); the log is what its sensors
measured and the thrust applied. ``flow.survey.swarm_pace: paced`` flies the same mission in
legs whose leader target advances at ``swarm_pace_mps`` (:func:`paced_log`). Output
``survey/log.json`` (every float exact, as JSON's shortest round-trip repr), which the ``flow``
stage estimates from. With ``source: guidance`` the flow stage surveys by itself and this stage
does not run.

The random streams keep the names they had when this survey ran inside the flow stage
(``flow/survey``, ``flow/irl/<group>``; :data:`dtrepro.stages.SPECS` ``rng_namespace``), so the
numbers are unchanged.
"""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from dtrepro.config import Scenario, SurveyConfig
from dtrepro.context import StageContext
from dtrepro.formation import desired_positions
from dtrepro.stages import common
from dtrepro.survey import SurveyLog

if TYPE_CHECKING:
    from dtrepro.simulate import SimSetup

LOG_FIELDS = ("t", "position_meas", "yaw_meas", "tau_applied", "initial_velocity")


def survey_mission(cfg: Scenario) -> Scenario:
    """The scenario the swarm survey flies: ``cfg`` itself (``flow.survey.swarm_depth:
    mission``), or with ``below_surface_band`` the formation's target lowered by

        Δz = max(0, max_i z_i^des − max_goal_depth_m)

    (z_i^des the desired final depths of the formation, eq 11) so that no desired position lies
    shallower than ``flow.survey.max_goal_depth_m``; starts, formation and links are unchanged."""
    survey = cfg.flow.survey
    if survey.swarm_depth == "mission":
        return cfg
    shallowest = float(desired_positions(cfg.swarm.target_m, cfg.swarm.ring_offsets_m)[:, 2].max())
    drop = max(0.0, shallowest - survey.max_goal_depth_m)
    target = [*cfg.swarm.target_m[:2], cfg.swarm.target_m[2] - drop]
    return cfg.model_copy(update={"swarm": cfg.swarm.model_copy(update={"target_m": target})})


def swarm_log(cfg: Scenario, ctx: StageContext) -> SurveyLog:
    """Survey data from the swarm's own first windows over the planned links (its mission, or
    the mission below the surface band: :func:`survey_mission`; flown as the mission or paced,
    :func:`paced_log`)."""
    from dtrepro.simulate import VARIANTS, simulate
    from dtrepro.stages import simulate as sim_stage

    cfg = survey_mission(cfg)
    survey = cfg.flow.survey
    links = sim_stage.read_links(ctx)
    no_current = common.zero_current()
    _, policies = sim_stage.learn(cfg, ctx, no_current, links)
    setup = sim_stage.build_setup(cfg, links, no_current, policies["auv"], policies["twin"])
    if survey.swarm_pace == "paced":
        return paced_log(replace(setup, dt_s=survey.dt_s), survey, ctx.sub_rng("survey"))
    setup = replace(setup, horizon_s=survey.duration_s, dt_s=survey.dt_s)
    res = simulate(setup, VARIANTS["no-dt-model"], ctx.sub_rng("survey"))
    return SurveyLog(
        t=res.t,
        position_meas=res.position_meas,
        yaw_meas=res.yaw_meas,
        tau_applied=res.tau,
        initial_velocity=np.zeros((cfg.swarm.n_auv, 4)),
        dt=survey.dt_s,
    )


def leg_targets(start_m: np.ndarray, target_m: np.ndarray, pace_mps: float,
                leg_steps: list[int], dt_s: float) -> np.ndarray:
    """The leader's target (m) of every leg, (n_legs, 3): at the end time t_k of leg k,

        p_k = p_0 + min(1, v t_k / ‖p_t − p_0‖) (p_t − p_0)

    (p_0 the leader's start, p_t its destination, v = ``pace_mps``), so the target advances at
    the pace along the straight line and stays at p_t once it is reached."""
    start = np.asarray(start_m, dtype=float)
    span = np.asarray(target_m, dtype=float) - start
    distance = float(np.linalg.norm(span))
    ends = np.cumsum(leg_steps) * dt_s
    fraction = np.minimum(1.0, pace_mps * ends / max(distance, 1e-12))
    return start[None, :] + fraction[:, None] * span[None, :]


def leg_step_counts(n_steps: int, leg_s: float, dt_s: float) -> list[int]:
    """Steps per leg: legs of round(leg_s / dt_s) steps, the last one the remainder."""
    per_leg = max(int(round(leg_s / dt_s)), 1)
    counts = [per_leg] * (n_steps // per_leg)
    return counts + ([n_steps % per_leg] if n_steps % per_leg else [])


def paced_log(setup: SimSetup, survey: SurveyConfig, rng: np.random.Generator) -> SurveyLog:
    """``flow.survey.swarm_pace: paced``: the swarm flies its mission in legs, each a run of the
    same closed loop (:func:`dtrepro.simulate.simulate`, ``no-dt-model``, the same policies and
    links) from the plant state the previous leg ended in, with the leader's target of
    :func:`leg_targets`; the controllers' filters restart at every leg. The legs' logs are joined
    (a leg's first measurement, of the state the previous leg's last one measured, is dropped),
    so the log is one record of ``duration_s`` from rest, as the estimator expects."""
    from dtrepro.simulate import VARIANTS, simulate

    n_steps = survey.n_steps
    steps = leg_step_counts(n_steps, survey.swarm_leg_s, survey.dt_s)
    leader = int(np.argmax(setup.geometry.beta))
    targets = leg_targets(setup.start_states[leader, 0:3], setup.geometry.target_m,
                          survey.swarm_pace_mps, steps, survey.dt_s)
    state = np.asarray(setup.start_states, dtype=float)
    positions, yaws, taus = [], [], []
    for k, (count, target) in enumerate(zip(steps, targets, strict=True)):
        leg = replace(setup, start_states=state, horizon_s=count * survey.dt_s,
                      geometry=replace(setup.geometry, target_m=target))
        res = simulate(leg, VARIANTS["no-dt-model"], rng)
        first = 0 if k == 0 else 1
        positions.append(res.position_meas[first:])
        yaws.append(res.yaw_meas[first:])
        taus.append(res.tau)
        state = res.x[-1]
    n = state.shape[0]
    return SurveyLog(
        t=np.arange(n_steps + 1) * survey.dt_s,
        position_meas=np.concatenate(positions),
        yaw_meas=np.concatenate(yaws),
        tau_applied=np.concatenate(taus),
        initial_velocity=np.zeros((n, 4)),
        dt=survey.dt_s,
    )


def log_document(log: SurveyLog) -> dict:
    """The log as a JSON document (arrays as nested lists, shapes in the docstring of
    :class:`~dtrepro.survey.SurveyLog`)."""
    return {**{name: np.asarray(getattr(log, name)).tolist() for name in LOG_FIELDS},
            "dt": float(log.dt)}


def log_from_document(doc: dict) -> SurveyLog:
    """Inverse of :func:`log_document` (bit-exact)."""
    return SurveyLog(**{name: np.asarray(doc[name], dtype=float) for name in LOG_FIELDS},
                     dt=float(doc["dt"]))


def run(cfg: Scenario, ctx: StageContext) -> None:
    ctx.writer.json("log.json", log_document(swarm_log(cfg, ctx)))
