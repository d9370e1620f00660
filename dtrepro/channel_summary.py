"""What a channel sweep says (issue 25): pure functions of a sweep's ``points.csv``.

A *case* is a point's overrides (its filled ``set:`` columns); the points of a case differ only
in their seed. :func:`summarise` tabulates, per scenario and case, the closed-loop bars of ``dt``
(the scenario's own pass columns), the sweep's extra bar on the final swarm error, what the
channel carried (transmissions, delivery ratio, age of information) and the energy claim: the
conventional baselines' energy over the twin's (``energy.ratio_nodt_over_dt``,
``energy.ratio_nodt_rejection_over_dt``, from the ledgers of the runs on the same channel) beside
whether the conventional baseline forms the swarm. The markdown it returns goes into
``docs/benchmarks.md`` (``python bench/channel.py DIR``) and ``dtrepro report --channel DIR``.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

#: the dt bars of the acceptance, by their scenario pass columns
DT_BARS = (
    "sim/dt:swarm.final_error_max_m",
    "sim/dt:leader.final_target_error_m",
    "sim/dt:swarm.min_inter_auv_distance_m",
    "sim/dt:swarm.min_obstacle_clearance_m",
    "sim/dt:twin.final_matching_error_max_m",
)
SAFETY_BARS = DT_BARS[2:4]
CONVENTIONAL_BARS = (
    "sim/no-dt-rejection:swarm.final_error_max_m",
    "sim/no-dt-rejection:leader.final_target_error_m",
)
LOOSE_SWARM_BAR = "pass:sim/dt:swarm.final_error_max_m <= 0.1"
#: the share of seeds a claim needs to be said to hold (19/20, the acceptance's count)
HOLDS_SHARE = 0.95

Case = tuple[tuple[str, str], ...]

_SHORT = {
    "comm.channel.loss.p": "loss {}",
    "comm.channel.extra_delay_s": "+{} s delay",
    "comm.window_T_w_s": "T_w {} s",
    "comm.sync_s": "sync {} s",
    "comm.sync.threshold_m": "threshold {} m",
    "comm.channel.outages": "outage",
    "comm.channel.loss.p_good_to_bad_per_step": "Gilbert-Elliott",
}


def read_points(sweep_dir: Path) -> list[dict[str, str]]:
    """The ``ok`` rows of a sweep's ``points.csv``."""
    with open(Path(sweep_dir) / "points.csv", newline="") as fh:
        return [r for r in csv.DictReader(fh) if r["status"] == "ok"]


def case_of(row: dict[str, str]) -> Case:
    """The point's overrides ``((key, value), ...)`` (its filled ``set:`` columns)."""
    return tuple((c[4:], v) for c, v in row.items() if c.startswith("set:") and v)


def case_label(case: Case) -> str:
    """A short name: ``ideal``, ``acoustic``, ``acoustic, loss 0.3, +0.5 s delay``, ..."""
    keys = dict(case)
    parts = [keys.get("comm.channel.kind", "ideal")]
    if keys.get("comm.sync.kind") == "event":
        parts.append("event")
    parts += [fmt.format(keys[k]) if "{}" in fmt else fmt for k, fmt in _SHORT.items() if k in keys]
    return ", ".join(parts)


def by_case(rows: Iterable[dict[str, str]], scenario: str) -> dict[Case, list[dict[str, str]]]:
    out: dict[Case, list[dict[str, str]]] = {}
    for r in rows:
        if r["scenario"] == scenario:
            out.setdefault(case_of(r), []).append(r)
    return out


def values(rows: Sequence[dict[str, str]], column: str) -> np.ndarray:
    """The finite numbers of ``column`` over ``rows``."""
    out = []
    for r in rows:
        try:
            out.append(float(r.get(column, "")))
        except ValueError:
            continue
    arr = np.asarray(out, dtype=float)
    return arr[np.isfinite(arr)]


def passes(rows: Sequence[dict[str, str]], columns: Sequence[str]) -> int:
    """How many rows pass every one of ``columns`` (``pass:`` prefixed or not)."""
    cols = [c if c.startswith("pass:") else f"pass:{c}" for c in columns]
    return sum(all(r.get(c) == "1" for c in cols) for r in rows)


def _median(rows, column: str, digits: int = 3) -> str:
    v = values(rows, column)
    return "–" if not v.size else f"{np.median(v):.{digits}g}"


def _band(rows, column: str) -> str:
    v = values(rows, column)
    if not v.size:
        return "–"
    p5, p50, p95 = np.percentile(v, [5, 50, 95])
    return f"{p50:.3g} [{p5:.3g}, {p95:.3g}]"


def _count(n: int, total: int) -> str:
    return f"{n}/{total}"


def _loose_count(rows: Sequence[dict[str, str]]) -> str:
    """The sweep's own 0.1 m swarm bar passed on how many rows; "–" when the sweep has no such
    bar (its column is missing, e.g. the figures sweep)."""
    if not rows or LOOSE_SWARM_BAR not in rows[0]:
        return "–"
    return _count(sum(r[LOOSE_SWARM_BAR] == "1" for r in rows), len(rows))


def claim_verdict(rows: Sequence[dict[str, str]]) -> str:
    """Whether "conventional approaches accomplish swarm control but use more energy" holds on
    these points: the conventional baseline with disturbance rejection meets its swarm and
    leader bars on ≥ 95 % of them, and uses more energy than dt on every one."""
    n = len(rows)
    if not n:
        return "no points"
    formed = passes(rows, CONVENTIONAL_BARS)
    ratio = values(rows, "m:energy/rejection:energy.ratio_nodt_rejection_over_dt")
    if not ratio.size:
        return "no energy ratio"
    more = int((ratio > 1.0).sum())
    holds = formed >= HOLDS_SHARE * n and more == n
    return (f"{'holds' if holds else 'does not hold'} (forms on {formed}/{n}; more energy on "
            f"{more}/{n})")


#: overrides that make a case a degraded channel (loss, outages)
DEGRADING_KEYS = ("comm.channel.loss.kind", "comm.channel.outages")


def claim_lines(sweep_dir: Path) -> list[str]:
    """One line per scenario: the energy claim's verdict on the ideal channel, on the plain
    acoustic one (:func:`claim_verdict`) and over the degraded cases (loss or outages: how many
    hold, and the one where the conventional baseline forms least often)."""
    rows = read_points(sweep_dir)
    out = []
    for scenario in dict.fromkeys(r["scenario"] for r in rows):
        cases = by_case(rows, scenario)
        parts = []
        for label, keys in (("ideal channel", {}), ("acoustic channel",
                                                   {"comm.channel.kind": "acoustic"})):
            members = next((m for c, m in cases.items() if dict(c) == keys), None)
            if members is not None:
                parts.append(f"{label}: {claim_verdict(members)}")
        degraded = {c: m for c, m in cases.items() if any(k in dict(c) for k in DEGRADING_KEYS)}
        if degraded:
            verdicts = {c: claim_verdict(m) for c, m in degraded.items()}
            held = sum(v.startswith("holds") for v in verdicts.values())
            worst = min(degraded, key=lambda c: passes(degraded[c], CONVENTIONAL_BARS)
                        / len(degraded[c]))
            parts.append(f"under loss or outages: holds in {held} of {len(degraded)} cases "
                         f"(fewest: {case_label(worst)}, {verdicts[worst]})")
        if parts:
            out.append(f"{scenario}: " + "; ".join(parts))
    return out


def _table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return lines


def _event_rows(cases: dict[Case, list[dict[str, str]]]) -> list[list[str]]:
    """Event sync against the default periodic sync and against periodic at another window."""
    periodic = next((m for c, m in cases.items() if dict(c) == {"comm.channel.kind": "acoustic"}),
                    None)
    if periodic is None:
        return []
    base = np.median(values(periodic, "m:sim/dt:comm.transmissions"))
    out = []
    for case, members in cases.items():
        keys = dict(case)
        if keys.get("comm.channel.kind") != "acoustic":
            continue
        if set(keys) - {"comm.channel.kind", "comm.sync.kind", "comm.sync.threshold_m",
                        "comm.window_T_w_s"}:
            continue
        tx = values(members, "m:sim/dt:comm.transmissions")
        fewer = (1.0 - np.median(tx) / base) * 100 if tx.size and base else math.nan
        out.append([
            case_label(case), _median(members, "m:sim/dt:comm.transmissions"),
            f"{fewer:.0f} %", _count(passes(members, DT_BARS), len(members)),
            _median(members, "m:sim/dt:swarm.final_error_max_m"),
            _median(members, "m:sim/dt:comm.age_mean_s"),
            _median(members, "m:sim/dt:comm.age_max_s"),
            _median(members, "m:energy:energy.dt_J"),
        ])
    return out


def summarise(sweep_dir: Path, title: str = "The acoustic channel") -> str:
    """The markdown tables of a channel sweep (module docstring)."""
    rows = read_points(sweep_dir)
    lines = [f"## {title} (`{Path(sweep_dir).name}` sweep)", ""]
    for scenario in dict.fromkeys(r["scenario"] for r in rows):
        cases = by_case(rows, scenario)
        seeds = sorted({int(r["seed"]) for r in rows if r["scenario"] == scenario})
        lines += [f"### {scenario} (seeds {seeds[0]}-{seeds[-1]})", ""]
        lines += _table(
            ("case", "ok", "dt: every bar", "dt: swarm ≤ 0.1 m", "dt: distance & clearance",
             "dt swarm error (m)", "dt leader error (m)", "transmissions", "delivered",
             "age mean / max (s)"),
            [[case_label(c), str(len(m)), _count(passes(m, DT_BARS), len(m)),
              _loose_count(m),
              _count(passes(m, SAFETY_BARS), len(m)),
              _band(m, "m:sim/dt:swarm.final_error_max_m"),
              _median(m, "m:sim/dt:leader.final_target_error_m"),
              _median(m, "m:sim/dt:comm.transmissions"),
              _median(m, "m:sim/dt:comm.delivery_ratio"),
              f"{_median(m, 'm:sim/dt:comm.age_mean_s')} / {_median(m, 'm:sim/dt:comm.age_max_s')}"]
             for c, m in cases.items()],
        )
        lines += ["", "The energy claim (conventional over dt, from the two runs' ledgers on the "
                  "same channel; median [5 %, 95 %]):", ""]
        lines += _table(
            ("case", "no-dt / dt", "no-dt-rejection / dt", "no-dt swarm error (m)",
             "no-dt-rejection: swarm & leader ≤ 0.05 m", "no-dt-rejection swarm error (m)",
             "no-dt-rejection min distance (m)", "claim"),
            [[case_label(c), _band(m, "m:energy:energy.ratio_nodt_over_dt"),
              _band(m, "m:energy/rejection:energy.ratio_nodt_rejection_over_dt"),
              _band(m, "m:sim/no-dt:swarm.final_error_max_m"),
              _count(passes(m, CONVENTIONAL_BARS), len(m)),
              _band(m, "m:sim/no-dt-rejection:swarm.final_error_max_m"),
              _band(m, "m:sim/no-dt-rejection:swarm.min_inter_auv_distance_m"), claim_verdict(m)]
             for c, m in cases.items()],
        )
        event = _event_rows(cases)
        if event:
            lines += ["", "Event-triggered against periodic sync (transmissions of dt, median; "
                      "fewer: against the default periodic acoustic case):", ""]
            lines += _table(("case", "transmissions", "fewer", "dt: every bar",
                             "dt swarm error (m)", "age mean (s)", "age max (s)", "dt energy (J)"),
                            event)
        lines.append("")
    return "\n".join(lines)
