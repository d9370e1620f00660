# Acceptance of the controller and flow issues (13, 14): the shipped defaults of every scenario on
# ten seeds other than the config seed, and the paper's controller reading where a scenario keeps
# an easier one (all three: control.policy_input=acceleration; lake, sea: control.barrier_form=
# potential_field; pool: eq10 already).
#   dtrepro sweep sweeps/acceptance.yaml --out results    # -> results/sweeps/acceptance/
name: acceptance
scenarios: [pool, lake, sea]
seeds: {first: 1, count: 10}
cases:
  - []
  - [control.policy_input=thrust, control.barrier_form=eq10]
timeout_s: 1800
