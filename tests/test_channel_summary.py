"""The channel sweep's claim lines (dtrepro/channel_summary.py) on a synthetic points.csv."""

from __future__ import annotations

import csv

from dtrepro.channel_summary import claim_lines

COLUMNS = ["point", "scenario", "seed", "status", "set:comm.channel.kind",
           "set:comm.channel.loss.kind", "set:comm.channel.loss.p", "set:comm.channel.outages",
           "m:energy/rejection:energy.ratio_nodt_rejection_over_dt",
           "pass:sim/no-dt-rejection:swarm.final_error_max_m",
           "pass:sim/no-dt-rejection:leader.final_target_error_m"]


def test_claim_lines_judge_the_degraded_cases_apart(tmp_path):
    # (channel, loss kind, loss p, outages, seeds on which the conventional baseline forms)
    cases = [("", "", "", "", 20), ("acoustic", "", "", "", 20),
             ("acoustic", "bernoulli", "0.3", "", 10),
             ("acoustic", "", "", "[{auv: 2, t0_s: 40.0, t1_s: 70.0}]", 19)]
    rows = []
    for k, (kind, loss, p, outages, forms) in enumerate(cases):
        for seed in range(1, 21):
            ok = "1" if seed <= forms else "0"
            rows.append([f"p{k}-{seed}", "pool", seed, "ok", kind, loss, p, outages,
                         "5.0" if not kind else "3.76", ok, ok])
    with open(tmp_path / "points.csv", "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(COLUMNS)
        writer.writerows(rows)
    (line,) = claim_lines(tmp_path)
    assert line.startswith("pool: ideal channel: holds (forms on 20/20; more energy on 20/20)")
    assert "acoustic channel: holds (forms on 20/20" in line
    assert ("under loss or outages: holds in 1 of 2 cases (fewest: acoustic, loss 0.3, does not "
            "hold (forms on 10/20; more energy on 20/20))") in line


def test_a_sweep_without_the_loose_bar_shows_a_dash_not_zero(tmp_path):
    from dtrepro.channel_summary import summarise

    with open(tmp_path / "points.csv", "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(COLUMNS)
        writer.writerows([[f"p{s}", "pool", s, "ok", "acoustic", "", "", "", "3.76", "1", "1"]
                          for s in (1, 2, 3)])
    row = next(line for line in summarise(tmp_path).splitlines() if line.startswith("| acoustic"))
    assert row.split(" | ")[3] == "–"  # case, ok, every bar, then the loose bar
