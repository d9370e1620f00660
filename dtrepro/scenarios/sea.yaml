# Near-shore sea experiment (paper: Results, "Experiment in the near-shore of sea"; Fig 7 and Fig 8).
# Frame: x sway, y surge, z heave UP (depths negative). Every number the paper gives is marked
# "paper"; everything else is a documented default (docs/paper-mapping.md).
name: sea
description: "Near-shore sea, two drifting cylinders (Fig 7, Fig 8)."
seed: 20253

flow:
  truth: rbf
  adcp_position_m: [4.5, 5.3, -0.4]            # paper: p_c
  adcp_velocity_mps: [-0.2, -0.28, -0.15]   # paper: v^c (m/s)
  # Truth "alpha*": P = 4 Gaussian neurons (layout not given), omega solved so v(p_c) = v^c exactly.
  # Layout chosen (random search) so the field stays near the reading: mean 0.25, max 0.48 m/s.
  neuron_centres_m:
    - [5.5, -1.2, -0.3]
    - [0.9, 7.1, 0.2]
    - [2.2, 7.7, -1.7]
    - [3.0, 2.1, -1.1]
  neuron_widths_m: [1.8, 2.9, 2.8, 1.8]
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
    # not given: every 2nd logged instant of each window as a relative and an absolute error (as
    # pool and lake; the paper's eq 4 samples once per window)
    samples_per_window: 100
    absolute_samples_per_window: 100
    step_lambda: 1.0        # paper Table 1: lambda
    delta_alpha: 0.3        # paper Table 1: delta_alpha (absolute; extra stop rules below)
    # data-driven start (notes, as the lake): constant currents on 3 s segments, an RBF fitted to
    # them, then eq (7); its own iterations/seconds are flow.init_iterations / flow.init_seconds
    # not given: a zero-mean prior (scale 20 m^3/s, a neuron peak speed of ~1-2 m/s at
    # sigma ~2 m) on omega in the start's static fit only, so a neuron the path hardly sees
    # gets no huge cancelling omega (sea seed 1: -1441) for eq (7) to undo (notes)
    start_weight_prior_m3ps: 20.0
    lm_initial_damping: 1.0e-5
    stat_tol: 0.01
    # (the field_tol_mps 1e-4 stop of sessions 2-5, tuned on the config seed, is gone: the
    # statistical stop above takes its scale from the fit's own residual variance)
    max_iterations: 250
  survey:
    source: guidance
    duration_s: 60.0
    dt_s: 0.05

swarm:
  target_m: [-0.6, 7.0, -0.1]          # paper: p_t
  # paper: gamma_12, gamma_23, gamma_34, gamma_41, read as gamma_ij = p_j - p_i (READING-NOTES)
  ring_offsets_m:
    - [0.4, 0.0, 0.0]
    - [-1.0, -0.2, -0.3]
    - [1.6, 0.0, 0.0]
    - [-1.0, 0.2, 0.3]
  # not given: the formation shape, 5.4 m short of the target, at rest
  start_positions_m:
    - [-0.6, 1.0, -0.3]
    - [-0.2, 1.0, -0.3]
    - [-1.2, 0.8, -0.6]
    - [0.4, 0.8, -0.6]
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

obstacles:               # paper: base centres and heights; radii not given; drift with the current
  - {base_centre_m: [-1.2, 4.3, -1.0], height_m: 1.4, radius_m: 0.15, drifting: true}
  - {base_centre_m: [0.9, 3.0, -1.0], height_m: 1.4, radius_m: 0.15, drifting: true}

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
  time_s: 42.0
  auvs: [3, 4]
  mass_drop_fraction: 0.3        # not given
  new_depth_m: -0.2              # paper: operating depth -0.4 -> -0.2 m

control:                 # the thrust-level IRL (the paper's reading, the default elsewhere) fails its
  policy: {kind: acceleration} # admissibility test on the twin at this current (0.42 m/s at the leader's
                         # formation point, PITFALLS "Thrust-level IRL"): the easier reading stays here
  barrier: {kind: eq10, pair: {kind: filtered}}  # eq (10)'s barrier (the paper's reading), its pair term on the filtered
                         # neighbour tracks: the raw 2 cm position noise at the 0.40 m
                         # spacing kicked it (dt swarm 0.060 > 0.05, session 6); filtered: every
                         # closed-loop bar on the config seed and 9/10 of seeds 1-10 (seed 8: dt
                         # leader 0.0592, 0.0587 under the potential field)

sim:
  dt_s: 0.05
  horizon_s: 150.0

thresholds:
  - {metric: flow.e_c_mean_mps, op: "<=", bound: 5.0e-3, paper: "5e-3 m/s (Fig 7e)"}
  - {metric: flow.baseline_over_estimate, op: ">=", bound: 10.0, paper: "n/a (constant-current baseline)"}
  - {metric: flow.iterations, op: "<=", bound: 10, paper: "n/a", expected: fail, reason: "the data start reading no truth (session 8: incremental start, geodesic LM) needs 12 iterations on the config seed and <= 10 on 6 of seeds 1-20 (median 18, max 250; docs/benchmarks.md Session 8); the truth-layout start needs 250 without the seed-tuned stop it passed with"}
  # closed loop with the twin (issue: closed loop); 'final' = mean over the last 10 % of the horizon
  - {metric: "sim/dt:swarm.final_error_max_m", op: "<=", bound: 0.05, paper: "converges to 0 (Fig 7(h))"}
  - {metric: "sim/dt:leader.final_target_error_m", op: "<=", bound: 0.05, paper: "reaches p_t (Property 3)"}
  - {metric: "sim/dt:swarm.min_inter_auv_distance_m", op: ">", bound: 0.25, paper: "> 0.25 m (Fig 7(j))"}
  - {metric: "sim/dt:swarm.min_obstacle_clearance_m", op: ">=", bound: 0.0, paper: "no collision (Fig 7(i))"}
  - {metric: "sim/dt:twin.final_matching_error_max_m", op: "<=", bound: 0.05, paper: "small (Fig 7(k))"}
  - {metric: "sim/dt:irl.table1_met", op: ">=", bound: 1, paper: "delta_V, delta_tau of Table 1"}
  # dt-literal: dt with every controller / eq (9) reading switch at the paper's value (thrust-level
  # IRL, eq (10)'s barrier, the virtual twin's own position); the same closed-loop bars as dt, and issue
  # 13's learning bars for the thrust policy (Table 1 rule within 15 iterations, data condition
  # number < 200, learned V vs twin rollout cost 25 % median / 50 % max, saturation < 5 %)
  - {metric: "sim/dt-literal:swarm.final_error_max_m", op: "<=", bound: 0.05, paper: "converges to 0 (Fig 7(h))", expected: fail, reason: "the thrust-level learner is not admissible at the sea's 0.42 m/s current (twin-group vehicle 2, after 2 retries; no closed loop is run) on the config seed (docs/benchmarks.md Session 7)"}
  - {metric: "sim/dt-literal:leader.final_target_error_m", op: "<=", bound: 0.05, paper: "reaches p_t (Property 3)", expected: fail, reason: "the thrust-level learner is not admissible at the sea's 0.42 m/s current (twin-group vehicle 2, after 2 retries; no closed loop is run) on the config seed (docs/benchmarks.md Session 7)"}
  - {metric: "sim/dt-literal:swarm.min_inter_auv_distance_m", op: ">", bound: 0.25, paper: "> 0.25 m (Fig 7(j))", expected: fail, reason: "the thrust-level learner is not admissible at the sea's 0.42 m/s current (twin-group vehicle 2, after 2 retries; no closed loop is run) on the config seed (docs/benchmarks.md Session 7)"}
  - {metric: "sim/dt-literal:swarm.min_obstacle_clearance_m", op: ">=", bound: 0.0, paper: "no collision (Fig 7(i))", expected: fail, reason: "the thrust-level learner is not admissible at the sea's 0.42 m/s current (twin-group vehicle 2, after 2 retries; no closed loop is run) on the config seed (docs/benchmarks.md Session 7)"}
  - {metric: "sim/dt-literal:twin.final_matching_error_max_m", op: "<=", bound: 0.05, paper: "small (Fig 7(k))", expected: fail, reason: "the thrust-level learner is not admissible at the sea's 0.42 m/s current (twin-group vehicle 2, after 2 retries; no closed loop is run) on the config seed (docs/benchmarks.md Session 7)"}
  - {metric: "sim/dt-literal:irl.admissible", op: ">=", bound: 1, paper: "policy iteration from an admissible policy (eq 16-17)", expected: fail, reason: "the thrust-level learner is not admissible at the sea's 0.42 m/s current (twin-group vehicle 2, after 2 retries; no closed loop is run) on the config seed (docs/benchmarks.md Session 7)"}
  - {metric: "sim/dt-literal:irl.table1_met", op: ">=", bound: 1, paper: "delta_V, delta_tau of Table 1", expected: fail, reason: "the thrust-level learner is not admissible at the sea's 0.42 m/s current (twin-group vehicle 2, after 2 retries; no closed loop is run) on the config seed (docs/benchmarks.md Session 7)"}
  - {metric: "sim/dt-literal:irl.iterations_to_table1", op: "<=", bound: 15, paper: "n/a (issue 13: Table 1 rule within 15 iterations)", expected: fail, reason: "the thrust-level learner is not admissible at the sea's 0.42 m/s current (twin-group vehicle 2, after 2 retries; no closed loop is run) on the config seed (docs/benchmarks.md Session 7)"}
  - {metric: "sim/dt-literal:irl.data_condition_number", op: "<", bound: 200, paper: "n/a (issue 13)", expected: fail, reason: "the thrust-level learner is not admissible at the sea's 0.42 m/s current (twin-group vehicle 2, after 2 retries; no closed loop is run) on the config seed (docs/benchmarks.md Session 7)"}
  - {metric: "sim/dt-literal:irl.value_vs_rollout_median_rel", op: "<=", bound: 0.25, paper: "n/a (issue 13: learned V vs rollout cost)", expected: fail, reason: "the thrust-level learner is not admissible at the sea's 0.42 m/s current (twin-group vehicle 2, after 2 retries; no closed loop is run) on the config seed (docs/benchmarks.md Session 7)"}
  - {metric: "sim/dt-literal:irl.value_vs_rollout_max_rel", op: "<=", bound: 0.5, paper: "n/a (issue 13)", expected: fail, reason: "the thrust-level learner is not admissible at the sea's 0.42 m/s current (twin-group vehicle 2, after 2 retries; no closed loop is run) on the config seed (docs/benchmarks.md Session 7)"}
  - {metric: "sim/dt-literal:control.thrust_saturation_fraction", op: "<", bound: 0.05, paper: "n/a (issue 13)", expected: fail, reason: "the thrust-level learner is not admissible at the sea's 0.42 m/s current (twin-group vehicle 2, after 2 retries; no closed loop is run) on the config seed (docs/benchmarks.md Session 7)"}
  # without the twin, the method's controller and model knowledge (Xi^DT prior, flow estimate,
  # twin-learned policies), exchange at every control step: the variant these bounds were set on
  - {metric: "sim/no-dt-model:swarm.final_error_max_m", op: "<=", bound: 0.05, paper: "swarm still achieved (Fig 8(a))"}
  - {metric: "sim/no-dt-model:leader.final_target_error_m", op: "<=", bound: 0.05, paper: "swarm still achieved"}
  - {metric: "sim/no-dt-model:swarm.min_inter_auv_distance_m", op: ">", bound: 0.25, paper: "> 0.25 m"}
  - {metric: "sim/no-dt-model:swarm.min_obstacle_clearance_m", op: ">=", bound: 0.0, paper: "no collision"}
  # the paper's baseline without DT models (refs 8-15): nominal parameters, no flow estimate,
  # exchange at every control step; its swarm errors are reported beside the paper's claim
  # (metric paper.claim in sim/no-dt/metrics.json), not judged here
  - {metric: "sim/no-dt:swarm.min_inter_auv_distance_m", op: ">", bound: 0.25, paper: "> 0.25 m"}
  - {metric: "sim/no-dt:swarm.min_obstacle_clearance_m", op: ">=", bound: 0.0, paper: "no collision"}
  - {metric: "energy.ratio_nodt_over_dt", op: ">=", bound: 3.0, paper: "higher without DT (Fig 8(b))"}
  # the conventional baseline that does the job (issue 25): no-dt with a disturbance observer on its
  # measured velocities (control.rejection); the paper says conventional approaches accomplish the
  # swarm task with more energy, so the energy ratio is judged against this one too (its distance and
  # clearance are judged like dt's; the sea's distance, 0.234 m on its config seed, is marked)
  - {metric: "sim/no-dt-rejection:swarm.final_error_max_m", op: "<=", bound: 0.05, paper: "conventional approaches accomplish swarm control"}
  - {metric: "sim/no-dt-rejection:leader.final_target_error_m", op: "<=", bound: 0.05, paper: "conventional approaches accomplish swarm control"}
  - {metric: "sim/no-dt-rejection:swarm.min_inter_auv_distance_m", op: ">", bound: 0.25, paper: "> 0.25 m", expected: fail, reason: "0.234 m on the config seed (AUVs 1-2 at t = 20.4 s); > 0.25 m on 19 of seeds 1-20, 0.250 on the other (docs/benchmarks.md Session 14, the conventional baseline's safety)"}
  - {metric: "sim/no-dt-rejection:swarm.min_obstacle_clearance_m", op: ">=", bound: 0.0, paper: "no collision"}
  - {metric: "energy/rejection:energy.ratio_nodt_rejection_over_dt", op: ">=", bound: 3.0, paper: "higher without DT (Fig 8(b))"}
  # changing environment, with matching (the full method)
  - {metric: "sim/matching:twin.final_matching_error_max_m", op: "<=", bound: 0.05, paper: "approaches 0 (Fig 8(e)-(f))"}
  - {metric: "sim/matching:swarm.final_error_max_m", op: "<=", bound: 0.05, paper: "approaches 0"}
  - {metric: "sim/matching:matching.changed_mass_error_final", op: "<=", bound: 0.1, paper: "Xi^DT -> Xi (Property 1)"}
  - {metric: "sim/matching:swarm.min_inter_auv_distance_m", op: ">", bound: 0.25, paper: "> 0.25 m"}
  - {metric: "sim/matching:swarm.min_obstacle_clearance_m", op: ">=", bound: 0.0, paper: "no collision"}
  # changing environment, without matching (refs 23-24): the paper's failure
  - {metric: "sim/no-matching:twin.final_matching_error_max_m", op: ">=", bound: 0.1, paper: "1.1 m (Fig 8(c)-(d))"}
  - {metric: "sim:matching.error_ratio_nomatch_over_match", op: ">=", bound: 5.0, paper: "1.1 m vs -> 0"}
  - {metric: "sim/no-matching:swarm.final_error_max_m", op: ">=", bound: 0.1, paper: "0.6325 m"}
