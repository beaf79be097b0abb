"""One ablation table over several seeds: each cell's mean and spread (sample standard
deviation) across the seeds' tables, and the benchmark's targets checked on the means.

A seed changes everything random in a row: weight initialisation, batch order, augmentation,
the closed-loop tracks' layout and traffic. The spread is what tells two rows apart: a
difference smaller than it is noise; each target also gets a paired bootstrap interval over the
seeds and test drives (`atn_model.bootstrap`), which says whether its verdict survives both.
"""

from __future__ import annotations

import math
import re
from dataclasses import replace
from typing import Any

from atn_model import bootstrap
from atn_model.config import SIM_TRACKS
from atn_model.table import (
    COLUMNS,
    CONSTANT_KEY,
    FIELDS,
    PAPER,
    VAL,
    AblationTable,
    Row,
    SeedTable,
    closed_loop_note,
    header,
    init_note,
    val_lines,
)

# The benchmark's targets, checked on the means over seeds.
RMSE_RATIO_TARGET = 0.7
# A row whose table predates the per-drive sums (test_drives) gets no interval, said so.
PREDATES = "no interval: run predates per-drive metrics"
FAILS = "closed_loop_failures_per_10km"
LEVEL_WORDS = f"{bootstrap.LEVEL:.0%} paired bootstrap"
INTERVAL_NOTE = (
    f"Intervals: {LEVEL_WORDS}, {bootstrap.RESAMPLES} resamples, each drawing the seeds and "
    "the test drives (clips) with replacement, the same draw for both rows; an RMSE target's "
    "statistic is the ratio of the two rows' mean over seeds of the RMSE pooled over the drawn "
    "drives, a failure target's the difference of the means per 10 km (seeds only: one "
    "closed-loop run per track and seed)."
)


def mean_sd(values: list[float | None]) -> tuple[float | None, float | None]:
    """Mean and sample standard deviation of the values present (sd None below two)."""
    xs = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    if not xs:
        return None, None
    m = sum(xs) / len(xs)
    if len(xs) < 2:
        return m, None
    return m, math.sqrt(sum((x - m) ** 2 for x in xs) / (len(xs) - 1))


def _combine_cell(cells: list[dict[str, Any] | None], column: str) -> dict[str, Any] | None:
    present = [c for c in cells if c]
    if not present:
        return None
    out: dict[str, Any] = {}
    for name in FIELDS[column]:
        per_seed = [c[name] for c in present]
        width = len(per_seed[0])
        stats = [mean_sd([v[i] for v in per_seed]) for i in range(width)]
        out[name] = {
            "mean": [s[0] for s in stats],
            "sd": [s[1] for s in stats],
            "seeds": per_seed,
        }
    return out


def _without_seed(training: str) -> str:
    return re.sub(r", seed -?\d+$", "", training)


def combine(tables: list[AblationTable], seeds: list[int]) -> SeedTable:
    """The seeds' tables (as `ablate` returns them, same rows) as one table of means."""
    if not tables or len(tables) != len(seeds):
        raise ValueError("need one table per seed")
    first = tables[0]
    rows = [
        Row(
            row.key,
            row.name,
            {c: _combine_cell([t.rows[i].get(c) for t in tables], c) for c in first.columns},
        )
        for i, row in enumerate(first.rows)
    ]
    table = SeedTable(
        seeds=list(seeds),
        columns=first.columns,
        rows=rows,
        # the first seed's settings stand for all, less its seed
        settings=replace(first.settings, training=_without_seed(first.settings.training)),
        paper=first.paper,
        per_seed=[f"seed-{s}/table.json" for s in seeds],
    )
    table.targets = targets(table, tables)
    return table


def _mean(table: SeedTable, key: str, column: str, name: str, i: int) -> float | None:
    row = next((r for r in table.rows if r.key == key), None)
    cell = row.get(column) if row else None
    return None if not cell else cell[name]["mean"][i]


def targets(table: SeedTable, tables: list[AblationTable] | None = None) -> list[dict[str, Any]]:
    """Each target of the benchmark, on the means: what, the figures, met or not (None: the
    table lacks the rows or columns to say); given the seeds' tables, its paired bootstrap
    interval too."""
    out = []
    nv = _mean(table, "nvidia", "sim", "rmse_deg", 1)
    atn = _mean(table, "base", "sim", "rmse_deg", 1)
    if nv is not None and atn is not None:
        ratio = atn / nv
        target = {
            "target": f"ATN sim test RMSE <= {RMSE_RATIO_TARGET:g} x NVIDIA's",
            "figures": f"{atn:.2f} / {nv:.2f} deg = {ratio:.2f}",
            "met": ratio <= RMSE_RATIO_TARGET,
        }
        if tables is not None:
            refs = (RMSE_RATIO_TARGET, 1.0)
            target["interval"] = _ratio_interval(tables, "base", "nvidia", "sim", refs, "ATN")
        out.append(target)
    for i, track in enumerate(SIM_TRACKS):
        if track == "desert":
            continue
        a = _mean(table, "base", "sim", "closed_loop_failures_per_10km", i)
        n = _mean(table, "nvidia", "sim", "closed_loop_failures_per_10km", i)
        if a is not None and n is not None:
            target = {
                "target": f"ATN closed-loop failures on {track} <= NVIDIA's",
                "figures": f"{a:.1f} / {n:.1f} per 10 km",
                "met": a <= n,
            }
            if tables is not None:
                target["interval"] = _failure_interval(tables, i)
            out.append(target)
    for column in (c for c in table.columns if c != VAL):  # validation is not a target
        floor = _mean(table, CONSTANT_KEY, column, "rmse_deg", 1)
        if floor is None:
            continue
        for row in table.rows:
            if row.key == CONSTANT_KEY:
                continue
            v = _mean(table, row.key, column, "rmse_deg", 1)
            if v is not None:
                target = {
                    "target": f"{row.key} beats the constant on {column} test RMSE",
                    "figures": f"{v:.2f} / {floor:.2f} deg",
                    "met": v < floor,
                }
                if tables is not None:
                    target["interval"] = _ratio_interval(
                        tables, row.key, CONSTANT_KEY, column, (1.0,), row.key
                    )
                out.append(target)
    return out


def _cells(tables: list[AblationTable], key: str, column: str) -> list[dict[str, Any] | None]:
    """One row's cell of a column in each seed's table (None: not run there)."""
    rows = [next((r for r in t.rows if r.key == key), None) for t in tables]
    return [r.get(column) if r else None for r in rows]


def _seed_values(
    tables: list[AblationTable], key: str, column: str, name: str, i: int
) -> list[float | None]:
    """One figure of a row in each seed's table (None where absent)."""
    figures = [(c or {}).get(name) for c in _cells(tables, key, column)]
    return [f[i] if f else None for f in figures]


def _ratio_interval(
    tables: list[AblationTable],
    key: str,
    against: str,
    column: str,
    references: tuple[float, ...],
    name: str,
) -> dict[str, Any]:
    """The paired bootstrap interval of a row's test RMSE over another's, in table.json's form:
    the interval and its line, or why there is none."""
    a, b = _cells(tables, key, column), _cells(tables, against, column)
    if not all(c and "test_drives" in c for c in (*a, *b)):
        return {"reason": PREDATES}
    try:
        iv = bootstrap.rmse_ratio(
            [bootstrap.Drives.from_dict(c["test_drives"]) for c in a],
            [bootstrap.Drives.from_dict(c["test_drives"]) for c in b],
        )
    except bootstrap.NoInterval as exc:
        return {"reason": str(exc)}
    against_name = "NVIDIA" if against == "nvidia" else against
    return {
        "statistic": f"{key} / {against} {column} test RMSE",
        **iv.to_dict(),
        "text": f"{LEVEL_WORDS} of {name} / {against_name} [{iv.low:.2f}, {iv.high:.2f}] "
        f"{iv.over()}: {bootstrap.verdict(iv, references)}",
    }


def _failure_interval(tables: list[AblationTable], track: int) -> dict[str, Any]:
    """The paired bootstrap interval of the ATN's closed-loop failures per 10 km minus
    NVIDIA's on one track, over the seeds."""
    a, b = (_seed_values(tables, key, "sim", FAILS, track) for key in ("base", "nvidia"))
    try:
        iv = bootstrap.difference(a, b)
    except bootstrap.NoInterval as exc:
        return {"reason": str(exc)}
    return {
        "statistic": f"base - nvidia failures per 10 km on {SIM_TRACKS[track]}",
        **iv.to_dict(),
        "text": f"{LEVEL_WORDS} of ATN - NVIDIA [{iv.low:.1f}, {iv.high:.1f}] per 10 km "
        f"{iv.over()}: {bootstrap.verdict(iv, (0.0,))}",
    }


def _pm(cell: dict[str, Any], name: str, digits: int) -> str:
    parts = []
    for m, sd in zip(cell[name]["mean"], cell[name]["sd"], strict=True):
        if m is None:
            parts.append("n/a")
        elif sd is None:
            parts.append(f"{m:.{digits}f}")
        else:
            parts.append(f"{m:.{digits}f}±{sd:.{digits}f}")
    return " / ".join(parts)


def markdown(table: SeedTable) -> str:
    """Table 1's layout with mean±sd over the seeds, the paper's figures and the targets."""
    cols = table.columns
    lines = header(cols, "Networks")
    for row in table.rows:
        line = f"| {row.name} |"
        for c in COLUMNS:
            if c not in cols:
                continue
            cell = row.get(c)
            if not cell:
                line += " | | |"
                continue
            fails = FIELDS[c][2]
            if c == "comma":  # the test split's figure, as Table 1 gives it
                cell = {**cell, fails: {k: v[1:] for k, v in cell[fails].items()}}
            line += f" {_pm(cell, 'rmse_deg', 2)} | {_pm(cell, 'mce_deg', 2)} |"
            line += f" {_pm(cell, fails, 1)} |"
        lines.append(line)
    seeds = ", ".join(str(s) for s in table.seeds)
    notes = [
        "",
        f"Mean±sd over seeds {seeds} (sample standard deviation; each seed's table is in "
        "seed-N/table.md). RMSE and MCE in degrees, train / test; simulator failures per 10 km "
        "closed loop on desert / suburb / mountain; Comma failures per 10 km by the "
        "recorded-data rule, test split.",
        *closed_loop_note(cols, table.settings),
        *init_note(table.settings),
        f"Training per seed: {table.settings.training}.",
        "",
        "The paper's Table 1 (test RMSE; failures per 10 km):",
    ]
    for row in table.rows:
        if row.key in PAPER:
            p = PAPER[row.key]
            notes.append(
                f"- {row.name}: sim {p[0][1]:g} deg, fails {'/'.join(f'{x:g}' for x in p[2])}; "
                f"comma {p[3][1]:g} deg, fails {p[5]:g}"
            )
    if table.targets:
        notes += ["", "Targets (on the means):"]
        for t in table.targets:
            mark = "met" if t["met"] else "NOT met"
            iv = t.get("interval")
            extra = f"; {iv.get('text') or iv['reason']}" if iv else ""
            notes.append(f"- {t['target']}: {t['figures']}: {mark}{extra}")
        if any(t.get("interval") for t in table.targets):
            notes.append(INTERVAL_NOTE)
    notes += val_lines(table.rows, table.columns, _pm)
    return "\n".join(lines + notes) + "\n"
