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
    vortex_truth_for_reading,
)
from dtrepro.formation import formation_offsets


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


def true_field(cfg: Scenario) -> FlowField:
    """The scenario's ground-truth current (never given to an estimator or a twin)."""
    f = cfg.flow
    if f.truth == "rbf":
        return rbf_truth_for_scenario(
            np.asarray(f.neuron_centres_m),
            np.asarray(f.neuron_widths_m),
            np.asarray(f.adcp_position_m),
            np.asarray(f.adcp_velocity_mps),
        )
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
    "start_states",
    "true_field",
    "twin_theta",
]
