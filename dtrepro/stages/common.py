"""Build a scenario's domain objects from its config (the wiring of config and library)."""

from __future__ import annotations

import numpy as np

from dtrepro.config import Scenario, VehicleParamsConfig
from dtrepro.control import BarrierSettings, IRLSettings, SwarmGeometry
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


def vehicle_params(cfg: VehicleParamsConfig) -> VehicleParams:
    """Eq (1) parameters from the config; ``volume_m3: null`` trims to neutral buoyancy."""
    vol = cfg.volume_m3
    if vol is None:
        vol = cfg.mass_kg / cfg.water_density_kg_m3
    return VehicleParams(
        mass_kg=cfg.mass_kg,
        inertia_z_kg_m2=cfg.inertia_z_kg_m2,
        added_mass=tuple(cfg.added_mass),
        linear_damping=tuple(cfg.linear_damping),
        quadratic_damping=tuple(cfg.quadratic_damping),
        volume_m3=vol,
        water_density_kg_m3=cfg.water_density_kg_m3,
        gravity_m_s2=cfg.gravity_m_s2,
        hull_height_m=cfg.hull_height_m,
    )


def plant_theta(cfg: Scenario) -> np.ndarray:
    """True parameters Ξ of every AUV (N, nθ)."""
    return stack_theta([vehicle_params(cfg.vehicle.plant)] * cfg.swarm.n_auv)


def twin_theta(cfg: Scenario) -> np.ndarray:
    """The twins' prior parameter set Ξ^DT (N, nθ): the plant's with the configured errors."""
    p = vehicle_params(cfg.vehicle.plant)
    e = cfg.vehicle.twin
    twin = VehicleParams(
        mass_kg=p.mass_kg * e.mass_factor,
        inertia_z_kg_m2=p.inertia_z_kg_m2,
        added_mass=tuple(a * e.added_mass_factor for a in p.added_mass),
        linear_damping=tuple(d * e.linear_damping_factor for d in p.linear_damping),
        quadratic_damping=tuple(d * e.quadratic_damping_factor for d in p.quadratic_damping),
        volume_m3=p.volume_m3,
        water_density_kg_m3=p.water_density_kg_m3,
        gravity_m_s2=p.gravity_m_s2,
        hull_height_m=p.hull_height_m,
    )
    return stack_theta([twin] * cfg.swarm.n_auv)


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


def barrier_settings(cfg: Scenario) -> BarrierSettings:
    c, s = cfg.control, cfg.safety
    return BarrierSettings(
        k_ij=c.k_ij,
        k_o=c.k_o,
        min_separation_m=s.min_separation_R_m,
        safe_distance_m=s.safe_distance_rho_m,
        auv_range_m=c.barrier_auv_range_m,
        obstacle_range_m=c.barrier_obstacle_range_m,
        gain=c.barrier_gain,
        gradient_cap=c.barrier_gradient_cap,
        tie_break=c.barrier_tie_break,
    )


def irl_settings(cfg: Scenario) -> IRLSettings:
    c = cfg.control
    return IRLSettings(
        input_weight=np.asarray(c.input_weight_R, dtype=float),
        yaw_weight=c.yaw_weight,
        delta_V=c.delta_V,
        delta_tau=c.delta_tau,
        rel_tol=c.irl_rel_tol,
        max_iterations=c.irl_max_iterations,
        interval_s=c.irl_interval_s,
        rollouts=c.irl_rollouts,
        rollout_s=c.irl_rollout_s,
        exploration_mps2=c.irl_exploration_mps2,
        dt_s=cfg.sim.dt_s,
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
    "barrier_settings",
    "geometry",
    "irl_settings",
    "layout_alpha",
    "plant_theta",
    "start_states",
    "true_field",
    "twin_theta",
    "vehicle_params",
]
