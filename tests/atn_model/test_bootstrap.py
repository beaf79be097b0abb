"""Paired bootstrap intervals of the ATN against NVIDIA (and any row against the constant) over
seeds and test drives, on per-drive squared-error sums made here where the answer is known."""

from __future__ import annotations

import json

import numpy as np
import pytest

from atn_data.progress import NO_PROGRESS
from atn_data.shard_set import ShardSet
from atn_model import bootstrap, seed_table
from atn_model.bootstrap import Drives
from atn_model.table import AblationTable


def _drives(sse, frames=None, clips=None) -> Drives:
    sse = np.asarray(sse, np.float64)
    frames = np.full(sse.size, 100.0) if frames is None else np.asarray(frames, np.float64)
    clips = tuple(clips or (f"suburb-{i:02d}" for i in range(sse.size)))
    return Drives(clips, frames, sse)


def _nvidia(seeds: int, drives: int) -> list[Drives]:
    """NVIDIA's sums on each drive of each seed: drives of unlike difficulty, seeds unlike."""
    rng = np.random.default_rng(5)
    hard = rng.uniform(1.0, 20.0, drives)
    return [_drives(hard * rng.uniform(0.5, 2.0) * 100.0) for _ in range(seeds)]


def test_errors_half_of_nvidias_on_every_drive_collapse_the_interval_to_half():
    nv = _nvidia(5, 12)
    # RMSE half: squared error a quarter, on every drive of every seed
    atn = [_drives(d.squared_error_deg2 / 4.0, d.frames, d.clips) for d in nv]
    iv = bootstrap.rmse_ratio(atn, nv)
    assert iv.low == pytest.approx(0.5) and iv.high == pytest.approx(0.5)
    assert (iv.seeds, iv.drives, iv.resamples) == (5, 12, bootstrap.RESAMPLES)
    assert iv.over() == "over 5 seeds x 12 drives"
    assert bootstrap.verdict(iv, (0.7, 1.0)) == "below 0.7, below 1"


def test_better_on_some_drives_and_worse_on_others_straddles_parity():
    nv = _nvidia(4, 10)
    factor = np.where(np.arange(10) % 2 == 0, 0.25, 4.0)  # RMSE half on five drives, double on five
    atn = [_drives(d.squared_error_deg2 * factor, d.frames, d.clips) for d in nv]
    iv = bootstrap.rmse_ratio(atn, nv)
    assert iv.low < 1.0 < iv.high
    assert bootstrap.verdict(iv, (1.0,)) == "includes 1"


def test_pairing_cancels_what_both_rows_share():
    """A seed or drive that is hard for both rows moves both alike: paired, the ratio stays."""
    nv = _nvidia(5, 12)
    rng = np.random.default_rng(9)
    atn = [_drives(d.squared_error_deg2 * rng.uniform(0.3, 0.4, 12), d.frames, d.clips) for d in nv]
    iv = bootstrap.rmse_ratio(atn, nv)
    assert np.sqrt(0.3) - 1e-9 <= iv.low < iv.high <= np.sqrt(0.4) + 1e-9


def test_same_inputs_give_the_same_interval_to_the_byte():
    nv = _nvidia(3, 7)
    atn = [_drives(d.squared_error_deg2[::-1], d.frames, d.clips) for d in nv]
    first = json.dumps(bootstrap.rmse_ratio(atn, nv).to_dict())
    assert json.dumps(bootstrap.rmse_ratio(atn, nv).to_dict()) == first
    other = json.dumps(bootstrap.rmse_ratio(atn, nv, seed=bootstrap.GENERATOR_SEED + 1).to_dict())
    assert other != first  # the generator's seed is what fixes it
    a, b = [1.0, 3.0, 2.0], [2.0, 2.5, 4.0]
    assert bootstrap.difference(a, b) == bootstrap.difference(a, b)


def test_one_seed_is_resampled_over_its_drives_only():
    nv = _nvidia(1, 12)
    factor = np.linspace(0.2, 1.6, 12)
    atn = [_drives(nv[0].squared_error_deg2 * factor, nv[0].frames, nv[0].clips)]
    iv = bootstrap.rmse_ratio(atn, nv)
    assert iv.seeds == 1 and iv.low < iv.high
    assert iv.over() == "over 12 drives of one seed (drives only)"
    with pytest.raises(bootstrap.NoInterval, match="one closed-loop run"):
        bootstrap.difference([1.0], [2.0])


def test_failures_difference_over_seeds():
    nv = [4.0, 6.0, 2.0, 8.0, 5.0]
    iv = bootstrap.difference([v - 1.0 for v in nv], nv)  # one fewer per 10 km in every seed
    assert iv.low == pytest.approx(-1.0) and iv.high == pytest.approx(-1.0)
    assert iv.drives is None and iv.over() == "over 5 seeds"
    mixed = bootstrap.difference([3.0, 7.0, 1.0, 9.0, 5.0], nv)  # worse on two, better on two
    assert mixed.low < 0.0 < mixed.high
    with pytest.raises(bootstrap.NoInterval, match="lacks"):
        bootstrap.difference([1.0, None], [2.0, 3.0])


def test_rows_scored_on_other_drives_get_no_interval():
    nv = _nvidia(2, 4)
    atn = [_drives(d.squared_error_deg2, d.frames, ("a", "b", "c", "d")) for d in nv]
    with pytest.raises(bootstrap.NoInterval, match="different test drives"):
        bootstrap.rmse_ratio(atn, nv)


def test_drives_of_a_report_keep_its_rmse():
    per_clip = {
        "suburb-1": {"frames": 40, "rmse_deg": 2.0},
        "suburb-0": {"frames": 10, "rmse_deg": 1.0},
        "suburb-2": {"frames": 0, "rmse_deg": None},  # nothing scored: no drive
    }
    d = bootstrap.drives_of(per_clip)
    assert d == {
        "clips": ["suburb-0", "suburb-1"],
        "frames": [10, 40],
        "squared_error_deg2": [10.0, 160.0],
    }
    pooled = np.sqrt(sum(d["squared_error_deg2"]) / sum(d["frames"]))
    assert pooled == pytest.approx(np.sqrt(170 / 50))


# The seed table, from seeds' tables as `ablate` writes them.


def _cell(rmse_test: float, fails: list[float], drives: Drives | None) -> dict:
    cell = {
        "rmse_deg": [1.0, rmse_test],
        "mce_deg": [0.1, 0.2],
        "closed_loop_failures_per_10km": fails,
        "recorded_failures_per_10km": [0.0, 0.0],
    }
    if drives is not None:
        cell["test_drives"] = {
            "clips": list(drives.clips),
            "frames": drives.frames.astype(int).tolist(),
            "squared_error_deg2": drives.squared_error_deg2.tolist(),
        }
    return cell


def _pooled(d: Drives) -> float:
    return float(np.sqrt(d.squared_error_deg2.sum() / d.frames.sum()))


def _tables(nv: list[Drives], atn: list[Drives], fails_nv, fails_atn, with_drives=True):
    const = [_drives(d.squared_error_deg2 * 9.0, d.frames, d.clips) for d in nv]
    tables = []
    for i in range(len(nv)):
        rows = [
            ("constant", const[i], [50.0, 60.0, 70.0]),
            ("nvidia", nv[i], [0.0, fails_nv[i], 2 * fails_nv[i]]),
            ("base", atn[i], [0.0, fails_atn[i], 2 * fails_atn[i]]),
        ]
        tables.append(
            AblationTable.from_dict(
                {
                    "columns": {"sim": "s"},
                    "rows": [
                        {
                            "key": k,
                            "name": k.upper(),
                            "sim": _cell(_pooled(d), f, d if with_drives else None),
                        }
                        for k, d, f in rows
                    ],
                    "settings": {"training": f"1 epochs, seed {i}", "closed_loop_km": 5.0},
                    "paper": {},
                    "order": [],
                }
            )
        )
    return tables


def test_seed_table_puts_each_targets_interval_beside_it():
    nv = _nvidia(3, 6)
    atn = [_drives(d.squared_error_deg2 / 4.0, d.frames, d.clips) for d in nv]
    tables = _tables(nv, atn, [4.0, 6.0, 8.0], [2.0, 4.0, 6.0])
    table = seed_table.combine(tables, [0, 1, 2])
    by = {t["target"]: t for t in table.targets}
    ratio = by["ATN sim test RMSE <= 0.7 x NVIDIA's"]
    assert ratio["met"] and ratio["interval"]["low"] == pytest.approx(0.5)
    assert ratio["interval"]["seeds"] == 3 and ratio["interval"]["drives"] == 6
    md = seed_table.markdown(table)
    assert (
        "- ATN sim test RMSE <= 0.7 x NVIDIA's: "
        f"{ratio['figures']}: met; 95% paired bootstrap of ATN / NVIDIA [0.50, 0.50] "
        "over 3 seeds x 6 drives: below 0.7, below 1" in md
    )
    suburb = by["ATN closed-loop failures on suburb <= NVIDIA's"]["interval"]
    assert suburb["low"] == pytest.approx(-2.0) and suburb["high"] == pytest.approx(-2.0)
    assert "ATN - NVIDIA [-2.0, -2.0] per 10 km over 3 seeds: below 0" in md
    const = by["base beats the constant on sim test RMSE"]["interval"]
    assert const["low"] == pytest.approx(1 / 6) and const["high"] == pytest.approx(1 / 6)
    assert "Intervals: 95% paired bootstrap, 2000 resamples" in md
    held = json.loads(json.dumps(table.to_dict()))
    assert held["targets"][0]["interval"] == ratio["interval"]
    again = seed_table.combine(_tables(nv, atn, [4.0, 6.0, 8.0], [2.0, 4.0, 6.0]), [0, 1, 2])
    assert json.dumps(again.to_dict()) == json.dumps(table.to_dict())


def test_one_seeds_table_says_its_interval_is_over_drives():
    nv = _nvidia(1, 8)
    atn = [_drives(nv[0].squared_error_deg2 * np.linspace(0.1, 1.5, 8), nv[0].frames, nv[0].clips)]
    table = seed_table.combine(_tables(nv, atn, [4.0], [2.0]), [7])
    md = seed_table.markdown(table)
    assert "over 8 drives of one seed (drives only)" in md
    assert "on suburb <= NVIDIA's: 2.0 / 4.0 per 10 km: met; no interval: one closed-loop" in md


def test_tables_without_per_drive_sums_say_so():
    nv = _nvidia(2, 4)
    table = seed_table.combine(_tables(nv, nv, [1.0, 2.0], [1.0, 2.0], with_drives=False), [0, 1])
    md = seed_table.markdown(table)
    assert "deg = 1.00: NOT met; no interval: run predates per-drive metrics" in md
    assert (
        md.count("no interval: run predates per-drive metrics") == 3
    )  # the ATN against NVIDIA, both rows against the constant
    failures = [t for t in table.targets if "closed-loop" in t["target"]]
    assert all("low" in t["interval"] for t in failures)  # failures need no per-drive sums


def test_ablates_tables_carry_each_test_drive_into_the_seed_table(train_data, tmp_path):
    """Through the real path: the constant's reports as `ablate` makes them, their test drives
    in the row, and two seeds' tables combined with an interval from those drives."""
    from atn_model.ablate import _entry, run_column
    from atn_model.config import AblateConfig, EvalConfig
    from atn_model.evaluate import ConstantReport, recorded_report, recorded_stretches
    from atn_model.table import Row, Settings

    shards = ShardSet.of(train_data["sim"])
    acfg = AblateConfig(sim=shards.root, out=tmp_path / "abl", rows=(), closed_loop_km=0.02)
    constant = run_column("sim", shards, acfg, NO_PROGRESS, lambda s: None)["constant"]
    drives = constant["test_drives"]
    stretches = recorded_stretches(shards, "test", constant["steering_deg"]).stretches
    clips = sorted({s.clip for s in stretches})
    assert drives["clips"] == clips and clips
    for clip, n, sse in zip(clips, drives["frames"], drives["squared_error_deg2"], strict=True):
        mine = [s for s in stretches if s.clip == clip]
        assert n == sum(s.pred.size for s in mine)
        assert sse == pytest.approx(sum(float(((s.pred - s.human) ** 2).sum()) for s in mine))
    pooled = np.sqrt(sum(drives["squared_error_deg2"]) / sum(drives["frames"]))
    assert pooled == pytest.approx(constant["rmse_deg"][1])

    def row(key: str, value: float) -> Row:
        """A row that steers `value` everywhere, scored as evaluate scores any model."""
        recorded = recorded_report(recorded_stretches(shards, "test", value), EvalConfig())
        rep = ConstantReport(key, value, str(shards.root), "test", "road_wheel", recorded)
        return Row(key, key, {"sim": _entry(rep, rep, "sim")})

    mean = constant["steering_deg"]
    tables = [
        AblationTable(
            {"sim": str(shards.root)},
            [Row("constant", "Constant", {"sim": constant}), row("nvidia", mean + 1.0)],
            Settings(training=f"1 epochs, seed {s}"),
            {},
        )
        for s in (0, 1)
    ]
    table = seed_table.combine(tables, [0, 1])
    (target,) = [t for t in table.targets if t["target"].startswith("nvidia beats")]
    assert target["interval"]["drives"] == len(clips) and target["interval"]["seeds"] == 2
    assert target["interval"]["low"] <= target["interval"]["high"]
    assert "95% paired bootstrap of nvidia / constant" in seed_table.markdown(table)
