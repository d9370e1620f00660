# What each reading of the paper changes: one case per reading switched away from the configs'
# choice, each on 10 seeds of every scenario; case [] is the configs' own reading (the baseline).
# summary.csv has one group per case (e.g. "comm.sync_s=2.0"), the report's readings table.
#
# The switches that exist today (docs/paper-mapping.md says why each config takes its value):
#   energy.T_b_reading  Table 1 "T_b 10^3 bps": the bit duration 1e-3 s (config) vs the factor 1e3
#   comm.sync_s         the exchanged part of each T_w window: 1 s (config) vs 0.5 s and 2 s
#   comm.own_position.kind  eq (9) own position: the twin's (config, eq 9 literally) vs measured
#   flow.survey.source  the estimator's data: guidance stand-in (config) vs the swarm's own run
#   flow.survey.swarm_depth  with source swarm: its mission (paper) vs the mission lowered below
#                       the surface band (only meaningful together with source=swarm)
#   flow.survey.swarm_pace  with source swarm: the mission at once (paper) vs paced legs whose
#                       leader target advances at swarm_pace_mps
#   flow.estimator.surface_band_samples  eq (4)-(7) leave out a vehicle's errors from its first
#                       measured depth in the twin's hull band on (config) vs keep every sample
#                       (swept with source=swarm: the guidance survey never enters the band)
#   control.barrier.kind  eq (10)'s barrier: eq10 (config, the paper) vs the earlier potential field
#   control.barrier.pair.kind  eq (10) pair term reads filtered neighbour tracks (config) vs raw sensed positions
#   control.barrier.kind=none  barrier terms on (config) vs off (what they carry; the *-crossing configs
#                       show it where it matters)
#   control.policy.kind  the learned policy's output: thrust tau_i (paper) vs an acceleration + inverse dynamics
#   control.policy.table1_norm  Table 1's rule on the functions V, tau (RMS over the twin data, paper)
#                       vs on their weights (with policy.kind=thrust)
#   control.policy.stop_rule  the thrust iteration stops at Table 1's rule (paper) vs a relative tolerance
#   flow.estimator.twin_parameters  eq (7) with the twin's prior (paper) vs the twin's mass, added mass and
#                       damping estimated with the flow (they then seed the sim stage's twins)
#
# To add a reading (the controller and flow issues add more: policy input level, no-dt baseline
# kind, barrier on/off, estimator start / family): add one case per non-default value, e.g.
#   - [control.some_switch=other_value]
# (a case may hold several overrides that only make sense together). Key paths are checked
# against the scenario schema before anything runs.
name: readings
scenarios: [pool, lake, sea]
seeds: {first: 1, count: 10}
cases:
  - []
  - [energy.T_b_reading=factor]
  - [comm.sync_s=0.5]
  - [comm.sync_s=2.0]
  - [comm.own_position.kind=measured]
  - [flow.survey.source=swarm]
  - [flow.survey.source=swarm, flow.survey.swarm_depth=below_surface_band]
  - [flow.survey.source=swarm, flow.estimator.surface_band_samples=keep]
  - [flow.survey.source=swarm, flow.survey.swarm_pace=paced]
  - [flow.survey.source=swarm, flow.survey.swarm_pace=paced, flow.survey.swarm_depth=below_surface_band]
  - [control.barrier.kind=potential_field]
  - [control.barrier.kind=none]
  - [control.barrier.pair.kind=measured]
  - [control.policy.kind=acceleration]
  - [control.policy.kind=thrust, control.policy.table1_norm=weights]
  - [control.policy.kind=thrust, control.policy.stop_rule=table1_and_relative]
  - [flow.estimator.family.start=truth_layout]
  - [flow.estimator.family.start=truth_layout, flow.estimator.start_strategy=local_currents]
  - [flow.estimator.family.n_neurons=select]
  - [flow.estimator.twin_parameters=estimated]
timeout_s: 1800
