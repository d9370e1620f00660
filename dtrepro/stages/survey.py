"""Stage ``survey``: the swarm's own first windows as survey data (``flow.survey.source: swarm``).

Inputs: ``topology/edges.csv`` (the planned links N_i). The learned swarm (eq 10-17, the planned
topology, exchange at every step) runs for ``flow.survey.duration_s`` with no knowledge of the
current (the controllers' flow is the configured layout with ω = 0); the log is what its sensors
measured and the thrust applied. Output ``survey/log.json`` (every float exact, as JSON's
shortest round-trip repr), which the ``flow`` stage estimates from. With ``source: guidance`` the
flow stage surveys by itself and this stage does not run.

The random streams keep the names they had when this survey ran inside the flow stage
(``flow/survey``, ``flow/irl/<group>``; :data:`dtrepro.stages.SPECS` ``rng_namespace``), so the
numbers are unchanged.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from dtrepro.config import Scenario
from dtrepro.formation import desired_positions
from dtrepro.runner import StageContext
from dtrepro.stages import common
from dtrepro.survey import SurveyLog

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
    the mission below the surface band: :func:`survey_mission`)."""
    from dtrepro.simulate import VARIANTS, simulate
    from dtrepro.stages import simulate as sim_stage

    cfg = survey_mission(cfg)
    links = sim_stage.read_links(ctx)
    no_current = common.zero_current()
    _, policies = sim_stage.learn(cfg, ctx, no_current, links)
    setup = sim_stage.build_setup(cfg, links, no_current, policies["auv"], policies["twin"])
    setup = replace(setup, horizon_s=cfg.flow.survey.duration_s, dt_s=cfg.flow.survey.dt_s)
    res = simulate(setup, VARIANTS["no-dt-model"], ctx.sub_rng("survey"))
    return SurveyLog(
        t=res.t,
        position_meas=res.position_meas,
        yaw_meas=res.yaw_meas,
        tau_applied=res.tau,
        initial_velocity=np.zeros((cfg.swarm.n_auv, 4)),
        dt=cfg.flow.survey.dt_s,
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
