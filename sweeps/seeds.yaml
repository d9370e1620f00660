# Spread over seeds: every scenario (and, through `dtrepro run`, all four variants: dt, no-dt,
# no-matching, matching) on 20 root seeds. Pass rates per threshold land in summary.csv
# (group ""); the config seeds (20251-20253) are the single runs of `dtrepro run`.
#   dtrepro sweep sweeps/seeds.yaml --out results        # -> results/sweeps/seeds/
name: seeds
scenarios: [pool, lake, sea]
seeds: {first: 1, count: 20}
timeout_s: 1800
