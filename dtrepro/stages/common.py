"""Build a scenario's domain objects from its config (the wiring of config and library)."""

from __future__ import annotations

import numpy as np

from dtrepro.config import Scenario
from dtrepro.control import SwarmGeometry
from dtrepro.dynamics import VehicleParams, stack_theta
from dtrepro.flow import (
    FlowField,
    RBFField,
    VortexField,
    VortexTube,
    make_alpha,
    rbf_truth_for_scenario,
    tidal_truth_for_reading,
    vortex_truth_for_reading,
)
from dtrepro.formation import desired_positions, formation_offsets
from dtrepro.oceans import RandomOcean, RandomOceanSettings, draw_random_ocean


def plant_theta(cfg: Scenario) -> np.ndarray:
    """True parameters Ξ of every AUV (N, nθ)."""
    return stack_theta([VehicleParams.from_config(cfg.vehicle.plant)] * cfg.swarm.n_auv)


def twin_theta(cfg: Scenario) -> np.ndarray:
    """The twins' prior parameter set Ξ^DT (N, nθ): the plant's with the configured errors."""
    plant = VehicleParams.from_config(cfg.vehicle.plant)
    return stack_theta([plant.with_twin_errors(cfg.vehicle.twin)] * cfg.swarm.n_auv)


def layout_alpha(cfg: Scenario) -> np.ndarray:
    """The configured neuron layout with zero weights (P, 5)."""
    f = cfg.flow
    return make_alpha(
        np.zeros(len(f.neuron_widths_m)),
        np.asarray(f.neuron_centres_m),
        np.asarray(f.neuron_widths_m),
    )


def zero_current() -> RBFField:
    """A field that is zero everywhere (one neuron of zero weight at the origin): the flow the
    controllers of a variant without a flow estimate assume. Reads nothing of the truth."""
    return RBFField(make_alpha(np.zeros(1), np.zeros((1, 3)), np.ones(1)))


def workspace_box(cfg: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """The swarm's workspace (m): the box of the start positions, the target and the desired final
    positions (section ``swarm`` only, so a stage building a random ocean reads no other section;
    the shipped scenarios' obstacles stand inside it grown by ``flow.random.workspace_margin_m``
    horizontally). Where a random ocean puts its neurons and its reading."""
    points = np.vstack(
        [
            np.asarray(cfg.swarm.start_positions_m, dtype=float),
            np.asarray([cfg.swarm.target_m], dtype=float),
            desired_positions(cfg.swarm.target_m, cfg.swarm.ring_offsets_m),
        ]
    )
    return points.min(axis=0), points.max(axis=0)


def random_ocean(cfg: Scenario) -> RandomOcean:
    """The seeded random in-class ocean of ``flow.random`` over the scenario's workspace."""
    lower, upper = workspace_box(cfg)
    return draw_random_ocean(RandomOceanSettings.from_config(cfg.flow.random), lower, upper)


def truth_reading(cfg: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """The ADCP reading (p_c in m, v^c in m/s) the truth reproduces: the scenario's, or the one a
    random ocean draws for itself."""
    if cfg.flow.truth == "random":
        ocean = random_ocean(cfg)
        return ocean.reading_position_m, ocean.reading_velocity_mps
    return np.asarray(cfg.flow.adcp_position_m), np.asarray(cfg.flow.adcp_velocity_mps)


def true_field(cfg: Scenario) -> FlowField:
    """The scenario's ground-truth current (never given to an estimator or a twin)."""
    f = cfg.flow
    if f.truth == "random":
        return random_ocean(cfg).field
    if f.truth == "rbf":
        return rbf_truth_for_scenario(
            np.asarray(f.neuron_centres_m),
            np.asarray(f.neuron_widths_m),
            np.asarray(f.adcp_position_m),
            np.asarray(f.adcp_velocity_mps),
        )
    if f.truth == "tidal":
        t = f.tidal
        return tidal_truth_for_reading(
            np.asarray(f.adcp_position_m),
            np.asarray(f.adcp_velocity_mps),
            shear_depth_m=t.shear_depth_m,
            veer_rad_per_m=t.veer_rad_per_m,
            cross_shear_fraction=t.cross_shear_fraction,
            cross_shear_width_m=t.cross_shear_width_m,
            tidal_period_s=t.tidal_period_s,
        )
    return _vortex_truth(cfg)


def _vortex_truth(cfg: Scenario) -> VortexField:
    """The Lamb-Oseen tubes of ``flow.vortex``, circulations matched to the ADCP reading."""
    f = cfg.flow
    v = f.vortex
    lengths = v.axial_lengths_m or [np.inf] * len(v.core_radii_m)
    tubes = tuple(
        VortexTube(
            centre_m=np.asarray(c),
            axis=np.asarray(a),
            circulation_m2ps=g,
            core_radius_m=r,
            axial_length_m=length,
        )
        for c, a, g, r, length in zip(
            v.axes_points_m,
            v.axes_directions,
            v.circulations_m2_s,
            v.core_radii_m,
            lengths,
            strict=False,
        )
    )
    return vortex_truth_for_reading(
        tubes, np.asarray(f.adcp_position_m), np.asarray(f.adcp_velocity_mps), mode="circulations"
    )


def geometry(cfg: Scenario, adjacency: np.ndarray) -> SwarmGeometry:
    n = cfg.swarm.n_auv
    beta = np.zeros(n)
    beta[0] = cfg.control.beta_leader
    return SwarmGeometry(
        offsets_m=formation_offsets(cfg.swarm.ring_offsets_m),
        adjacency=adjacency.astype(bool),
        target_m=np.asarray(cfg.swarm.target_m, dtype=float),
        beta=beta,
        alpha_bar=cfg.control.alpha_bar,
        desired_yaw_rad=cfg.swarm.start_yaw_rad,
    )


def start_states(cfg: Scenario) -> np.ndarray:
    n = cfg.swarm.n_auv
    x = np.zeros((n, 8))
    x[:, :3] = np.asarray(cfg.swarm.start_positions_m)
    x[:, 3] = cfg.swarm.start_yaw_rad
    return x


__all__ = [
    "RBFField",
    "VortexField",
    "geometry",
    "layout_alpha",
    "plant_theta",
    "random_ocean",
    "start_states",
    "true_field",
    "truth_reading",
    "twin_theta",
    "zero_current",
    "workspace_box",
]
