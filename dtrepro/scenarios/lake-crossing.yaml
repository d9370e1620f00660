# Barrier test on the lake scenario (issue 13): lake.yaml with AUVs 3 and 4 swapped at the start
# (their direct paths cross) and one more obstacle on the leader's straight path; short horizon.
# Lake experiment (paper: Results, "Experiment in the lake environment"; Fig 5 and Fig 6).
# Frame: x sway, y surge, z heave UP (depths negative). Every number the paper gives is marked
# "paper"; everything else is a documented default (docs/paper-mapping.md).
name: lake-crossing
description: Barrier test on the lake geometry — an obstacle on the leader's straight path, AUVs 3 and 4 crossing.
seed: 20252

flow:
  truth: rbf
  adcp_position_m: [3.5, 4.1, -0.3]            # paper: p_c
  adcp_velocity_mps: [0.1, -0.12, -0.08]   # paper: v^c (m/s)
  # Truth "alpha*": P = 4 Gaussian neurons (layout not given), omega solved so v(p_c) = v^c exactly.
  neuron_centres_m:
    - [-1.5, 2.0, -1.2]
    - [2.5, 3.0, 0.2]
    - [0.0, 6.5, 0.4]
    - [4.0, 6.0, -1.4]
  neuron_widths_m: [1.8, 2.0, 1.8, 1.6]
  # Out-of-class truth (select with --set flow.truth=vortex): finite Lamb-Oseen tubes, circulations
  # solved so the field reproduces the ADCP reading; reported as e_c / RMSE, no threshold of its own.
  vortex:
    axes_points_m: [[-1.0, 2.0, -1.0], [1.5, 5.0, -1.0], [0.0, 4.0, -1.0]]
    axes_directions: [[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [1.0, 1.0, 0.0]]
    core_radii_m: [1.5, 1.5, 1.5]
    circulations_m2_s: [0.2, -0.2, 0.1]
    axial_lengths_m: [3.0, 3.0, 3.0]
  estimator:
    windows_M: 6            # paper Table 1: M
    # not given: every 2nd logged instant of each window (200 steps) as a relative and an absolute
    # error (the paper's eq 4 samples once per window); 10/1 left e_c at 2.1e-3 (noise floor)
    samples_per_window: 100
    absolute_samples_per_window: 100
    step_lambda: 1.0        # paper Table 1: lambda
    delta_alpha: 0.3        # paper Table 1: delta_alpha (absolute; a statistical stop is added)
    # not given: a zero-mean prior (scale 20 m^3/s, a neuron peak speed of ~1-2 m/s at
    # sigma ~2 m) on omega in the start's static fit only, so a neuron the path hardly sees
    # gets no huge cancelling omega (sea seed 1: -1441) for eq (7) to undo (notes)
    start_weight_prior_m3ps: 20.0
    lm_initial_damping: 1.0e-5   # the start is close: begin near Gauss-Newton (1e-3: 13 it)
    stat_tol: 0.01          # stop when the GN step left is < 0.14 standard errors (notes)
  survey:
    source: guidance
    duration_s: 60.0
    dt_s: 0.05

swarm:
  target_m: [-0.2, 7.2, -0.1]          # paper: p_t
  # paper: gamma_12, gamma_23, gamma_34, gamma_41, read as gamma_ij = p_j - p_i (READING-NOTES)
  ring_offsets_m:
    - [0.4, 0.0, 0.0]
    - [-0.8, -0.2, -0.3]
    - [1.2, 0.0, 0.0]
    - [-0.8, 0.2, 0.3]
  # not given: the formation shape, 5.4 m short of the target, at rest
  # crossing: AUVs 3 and 4 start on each other's side, so their direct paths cross
  start_positions_m:
    - [-0.2, 1.2, -0.3]
    - [0.2, 1.2, -0.3]
    - [0.6, 1.0, -0.6]
    - [-0.6, 1.0, -0.6]
  start_yaw_rad: 1.5707963267948966   # facing +y (surge along the travel direction)

vehicle:
  plant: {}              # BlueROV2 Heavy (shared/reference/vehicle-parameters.md), trimmed neutral
  twin:                  # the twin's prior Xi^DT: the plant's parameters with modelling errors
    mass_factor: 1.0               # not given: prior errors of +-2 % on added mass and damping
    weight_factor: 1.0             # the trim W - B known (mass_factor scales mass and volume)
    added_mass_factor: 1.02
    linear_damping_factor: 0.98
    quadratic_damping_factor: 1.02
  thrust_limits: [80.0, 80.0, 80.0, 10.0]

sensors:                 # the paper's sensor class: UWB/USBL position, depth sensor, IMU yaw
  position_sigma_m: 0.02
  depth_sigma_m: 0.01
  yaw_sigma_deg: 0.5

obstacles:               # paper: base centre and height; radius not given; drifts with the current
  - {base_centre_m: [0.0, 4.0, -1.0], height_m: 1.4, radius_m: 0.15, drifting: true}
  - {base_centre_m: [-0.2, 2.6, -1.0], height_m: 1.4, radius_m: 0.15, drifting: false}   # crossing: on the leader's straight path

safety:
  safe_distance_rho_m: 0.25    # paper Table 1: rho
  min_separation_R_m: 0.2      # paper Table 1: R#
  sensing_radius_m: 1.5

topology:
  cap: 3                 # paper eq (8): d_i <= 3
  maximal: true          # paper eq (8), third constraint
  mission_bits: 256.0

comm:
  window_T_w_s: 5.0      # paper Table 1: T_w
  sync_s: 1.0            # not given: first part of T_w with real exchange
  message_bits: 256.0

energy:
  model: paper
  E_elec_J_per_bit: 5.0e-08      # paper Table 1 printed "50^-9 kJ/bit", read 50 nJ/bit
  bit_rate_bps: 1000.0           # paper Table 1 printed "T_b 10^3 bps"
  T_b_reading: bit_duration      # T_b = 1/bit_rate_bps = 1e-3 s (factor: the printed 1e3)
  C: 1.3281566172707193e-09      # paper Table 1 printed "4.2 * 10^-9.5"
  H_m: 0.15                      # paper Table 1
  P_f_per_m: 0.035               # paper Table 1 P(f_bar), read per metre
  f_bar_kHz: 10.0                # paper Table 1 printed "10Hz"

change:                  # changing-environment experiment (paper: mass of AUVs 3, 4 drops)
  time_s: 5.0
  auvs: [3, 4]
  mass_drop_fraction: 0.3        # not given
  new_depth_m: -0.2              # paper: operating depth -0.4 -> -0.2 m

control:                 # the parent scenario's policy reading (docs/paper-mapping.md, eq 11-17); the
  policy: {kind: acceleration} # barrier form stays eq (10)'s, the reading this test is about

sim:
  dt_s: 0.05
  horizon_s: 10.0           # crossing: as short as shows the encounters

thresholds:
  # the barrier test (issue 13): every distance kept with the barriers on; with
  # control.barrier.kind=none the same run collides (tests/test_barriers.py)
  - {metric: "sim/dt:swarm.min_inter_auv_distance_m", op: ">", bound: 0.25, paper: "> 0.25 m"}
  - {metric: "sim/dt:swarm.min_obstacle_clearance_m", op: ">=", bound: 0.0, paper: "no collision"}
  - {metric: "sim/no-dt:swarm.min_inter_auv_distance_m", op: ">", bound: 0.25, paper: "> 0.25 m"}
  - {metric: "sim/no-dt:swarm.min_obstacle_clearance_m", op: ">=", bound: 0.0, paper: "no collision"}
