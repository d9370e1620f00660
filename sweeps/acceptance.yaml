# Acceptance of the controller and flow issues (13, 14): the shipped defaults of every scenario on
# ten seeds other than the config seed. Every point also runs sim/dt-literal (dt with every
# controller / eq 9 reading at the paper's value), so the paper's readings are judged on the same
# seeds without a case of their own.
#   dtrepro sweep sweeps/acceptance.yaml --out results    # -> results/sweeps/acceptance/
name: acceptance
scenarios: [pool, lake, sea]
seeds: {first: 1, count: 10}
cases:
  - []
timeout_s: 3000
