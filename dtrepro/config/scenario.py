"""The ``change``, ``sim`` and ``thresholds`` sections, the whole ``Scenario`` and its
cross-section rules."""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import Field, field_validator, model_validator

from dtrepro.config._base import (
    SAFE_NAME,
    FieldRuleError,
    FiniteFloat,
    PositiveFloat,
    Strict,
)
from dtrepro.config.control import ControlConfig, MatchingConfig
from dtrepro.config.flow import FlowConfig
from dtrepro.config.swarm import (
    CommConfig,
    EnergyConfig,
    ObstacleConfig,
    SafetyConfig,
    SensorConfig,
    SwarmConfig,
    TopologyConfig,
    VehicleConfig,
)


class ChangeConfig(Strict):
    """The changing-environment experiment (issue: matching)."""

    time_s: PositiveFloat = Field(42.0, description="mid-window, so one sync straddles it")
    auvs: Annotated[list[Annotated[int, Field(ge=1)]], Field(min_length=1)] = Field(
        [3, 4], description="the changed AUVs, 1-based, each once"
    )
    mass_drop_fraction: Annotated[float, Field(gt=0, le=0.5)] = 0.3
    new_depth_m: Annotated[float, Field(lt=0)] = Field(
        -0.2, description="the changed AUVs' new desired depth (m, below the surface)"
    )

    @field_validator("auvs")
    @classmethod
    def _each_once(cls, v: list[int]) -> list[int]:
        repeated = sorted({a for a in v if v.count(a) > 1})
        if repeated:
            raise ValueError(f"AUV {repeated[0]} is named more than once")
        return v


class SimConfig(Strict):
    dt_s: PositiveFloat = 0.05
    horizon_s: PositiveFloat = 150.0

    @model_validator(mode="after")
    def _one_step(self) -> SimConfig:
        if self.dt_s > self.horizon_s:
            raise FieldRuleError("dt_s", f"{self.dt_s} s exceeds horizon_s = {self.horizon_s} s")
        return self


class Threshold(Strict):
    """One acceptance bar: ``metric op bound``.

    ``expected: fail`` marks a claim that did not reproduce after real attempts: it is still
    judged and shown, apart, but does not gate ``check`` (and passing it is reported as an
    unexpected pass). ``reason`` is then required: one line, with a pointer to the measurement in
    ``docs/benchmarks.md``.
    """

    metric: str
    op: Literal["<=", "<", ">=", ">"]
    bound: FiniteFloat
    paper: str = ""
    expected: Literal["pass", "fail"] = "pass"
    reason: str = ""

    @model_validator(mode="after")
    def _reason_for_expected_fail(self) -> Threshold:
        if self.expected == "fail" and not self.reason.strip():
            raise FieldRuleError(
                "reason", "a threshold marked expected: fail needs a one-line reason"
            )
        return self


class Scenario(Strict):
    name: str = Field(
        description="the results directory OUT/<name>/: letters, digits, '.', '_', '-', starting "
        "with a letter or digit"
    )
    description: str = ""
    seed: int = Field(0, ge=0, description="root seed (numpy SeedSequence: non-negative)")
    flow: FlowConfig
    swarm: SwarmConfig
    vehicle: VehicleConfig = VehicleConfig()
    sensors: SensorConfig = SensorConfig()
    obstacles: list[ObstacleConfig] = []
    safety: SafetyConfig = SafetyConfig()
    topology: TopologyConfig = TopologyConfig()
    comm: CommConfig = CommConfig()
    energy: EnergyConfig = EnergyConfig()
    control: ControlConfig = ControlConfig()
    matching: MatchingConfig = MatchingConfig()
    change: ChangeConfig = ChangeConfig()
    sim: SimConfig = SimConfig()
    thresholds: list[Threshold] = []

    @field_validator("name")
    @classmethod
    def _safe_name(cls, v: str) -> str:
        if not SAFE_NAME.fullmatch(v):
            raise ValueError(
                f"{v!r} is not a safe directory name (1-100 of letters, digits, '.', '_', '-', "
                "starting with a letter or digit)"
            )
        return v

    @model_validator(mode="after")
    def _cross_section_rules(self) -> Scenario:
        """Rules that join sections: change, obstacles, sampling, eq (8) cap."""
        _check_change(self)
        _check_obstacles_clear(self)
        _check_sampling(self)
        _check_degree_cap(self)
        _check_channel(self)
        _check_survey_plan(self)
        self.energy.check_path_exponent(workspace_diagonal_m(self))
        return self


def _check_survey_plan(cfg: Scenario) -> None:
    """A coverage survey's legs fit its duration at the guidance's speed and stay in the
    operating region (:func:`dtrepro.survey_plan.coverage_track_problem`)."""
    survey = cfg.flow.survey
    if survey.plan != "coverage":
        return
    import numpy as np

    from dtrepro.survey_plan import coverage_track_problem, operating_box

    starts = np.asarray(cfg.swarm.start_positions_m, dtype=float)
    lower, upper = operating_box(np.vstack([starts, np.asarray(cfg.swarm.desired_positions_m())]),
                                 np.asarray(cfg.flow.grid_margin_m))
    problem = coverage_track_problem(starts, lower, upper, survey.coverage_legs,
                                     survey.max_goal_depth_m, survey.guidance_max_speed_mps,
                                     survey.duration_s)
    if problem is not None:
        raise FieldRuleError(*problem)


def _check_channel(cfg: Scenario) -> None:
    """The acoustic channel's TDMA round fits the window T_w, its outages name AUVs that exist
    inside the horizon, and event-triggered sync runs on the acoustic channel with a minimum
    interval of at least one round."""
    comm, n, horizon = cfg.comm, cfg.swarm.n_auv, cfg.sim.horizon_s
    channel, sync = comm.channel, comm.sync
    if channel.kind == "ideal":
        if sync.kind == "event":
            raise FieldRuleError(
                "comm.sync.kind",
                "event needs comm.channel.kind: acoustic (the ideal channel has no slots)",
            )
        return
    per_slot = cfg.topology.cap if channel.energy_per == "unicast" else 1
    round_s = channel.round_s(n, comm.message_bits, cfg.energy.bit_rate_bps, per_slot)
    if round_s > comm.window_T_w_s:
        raise FieldRuleError(
            "comm.channel",
            f"one TDMA round takes {round_s:.3g} s, longer than comm.window_T_w_s = "
            f"{comm.window_T_w_s:g} s",
        )
    for k, outage in enumerate(channel.outages):
        where = f"comm.channel.outages.{k}"
        if outage.t0_s >= horizon:
            raise FieldRuleError(
                f"{where}.t0_s", f"{outage.t0_s:g} s is not inside sim.horizon_s = {horizon:g} s"
            )
        if outage.t1_s > horizon:
            raise FieldRuleError(
                f"{where}.t1_s", f"{outage.t1_s:g} s is after sim.horizon_s = {horizon:g} s"
            )
        named = [outage.auv] if outage.auv is not None else list(outage.link)
        key = "auv" if outage.auv is not None else "link"
        if max(named) > n:
            raise FieldRuleError(f"{where}.{key}", f"names AUV {max(named)}, but the swarm has {n}")
    if sync.kind == "event" and sync.min_interval_s < round_s:
        raise FieldRuleError(
            "comm.sync.min_interval_s",
            f"{sync.min_interval_s:g} s is shorter than one TDMA round ({round_s:.3g} s)",
        )


def _check_change(cfg: Scenario) -> None:
    """The changed AUVs exist (1..N) and the change happens inside the horizon."""
    n = cfg.swarm.n_auv
    for k, a in enumerate(cfg.change.auvs):
        if a > n:
            raise FieldRuleError(f"change.auvs.{k}", f"names AUV {a}, but the swarm has {n}")
    if cfg.change.time_s >= cfg.sim.horizon_s:
        raise FieldRuleError(
            "change.time_s",
            f"{cfg.change.time_s} s is not inside sim.horizon_s = {cfg.sim.horizon_s} s "
            "(the change would never happen)",
        )


def _check_obstacles_clear(cfg: Scenario) -> None:
    """Every start and desired position keeps ρ from every obstacle (cylinder, base + height)."""
    rho = cfg.safety.safe_distance_rho_m
    starts = cfg.swarm.start_positions_m
    points = [(f"swarm.start_positions_m.{i}", p) for i, p in enumerate(starts)]
    desired = cfg.swarm.desired_positions_m()
    points += [(f"the desired position of AUV {i + 1}", p) for i, p in enumerate(desired)]
    for k, obst in enumerate(cfg.obstacles):
        cx, cy, cz = obst.base_centre_m
        for what, p in points:
            in_band = cz - rho <= p[2] <= cz + obst.height_m + rho
            gap = math.hypot(p[0] - cx, p[1] - cy) - obst.radius_m
            if in_band and gap <= rho:
                raise FieldRuleError(
                    f"obstacles.{k}",
                    f"lies within safety.safe_distance_rho_m = {rho} m of {what} "
                    f"({[round(c, 6) for c in p]})",
                )


def _check_sampling(cfg: Scenario) -> None:
    """The survey holds the estimator's M windows and its local-currents segments (5 steps at
    least, as ``estimation.local_currents``; the truth-layout start's and the data start's); an
    IRL rollout holds one interval."""
    steps = cfg.flow.survey.n_steps
    if cfg.flow.estimator.windows_M > steps:
        raise FieldRuleError(
            "flow.estimator.windows_M",
            f"{cfg.flow.estimator.windows_M} windows do not fit the survey's {steps} steps "
            "(flow.survey.duration_s / dt_s): at most one window per step",
        )
    e = cfg.flow.estimator
    segment_steps = int(round(e.init_segment_s / cfg.flow.survey.dt_s))
    if e.start_strategy == "local_currents" and not 5 <= segment_steps <= steps:
        raise FieldRuleError(
            "flow.estimator.init_segment_s",
            f"{e.init_segment_s} s gives {segment_steps} survey steps; the local_currents start "
            f"needs 5..{steps} (flow.survey.duration_s / dt_s)",
        )
    for length in e.family.segment_s if e.family.start == "data" else []:
        family_steps = int(round(length / cfg.flow.survey.dt_s))
        if not 5 <= family_steps <= steps:
            raise FieldRuleError(
                "flow.estimator.family.segment_s",
                f"{length} s gives {family_steps} survey steps; the data start needs "
                f"5..{steps} (flow.survey.duration_s / dt_s)",
            )
    dt = cfg.sim.dt_s
    c = cfg.control
    rollout_steps = int(round(c.irl.rollout_s / dt))
    interval_steps = max(1, int(round(c.irl.interval_s / dt)))
    if rollout_steps < interval_steps:
        raise FieldRuleError(
            "control.irl.rollout_s",
            f"{c.irl.rollout_s} s is shorter than one IRL interval "
            f"(control.irl.interval_s = {c.irl.interval_s} s at sim.dt_s = {dt} s)",
        )


def _check_degree_cap(cfg: Scenario) -> None:
    """Eq (8): a connected graph on N > 2 vehicles needs a degree cap of at least 2."""
    n = cfg.swarm.n_auv
    if n > 2 and cfg.topology.cap < 2:
        raise FieldRuleError(
            "topology.cap",
            f"cap {cfg.topology.cap} admits no connected graph on N = {n} AUVs (eq 8 needs >= 2)",
        )


def workspace_diagonal_m(cfg: Scenario) -> float:
    """The diagonal (m) of the swarm's operating region: the box of the start and desired final
    positions grown by ``flow.grid_margin_m`` (capped at the surface z = 0), the region the flow
    grid covers; no two AUVs of the mission are farther apart."""
    points = [*cfg.swarm.start_positions_m, *cfg.swarm.desired_positions_m()]
    margin = cfg.flow.grid_margin_m
    lower = [min(p[k] for p in points) - margin[k] for k in range(3)]
    upper = [max(p[k] for p in points) + margin[k] for k in range(3)]
    upper[2] = min(upper[2], 0.0)
    return math.dist(lower, upper)
