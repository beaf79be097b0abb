"""`ablate --seeds`: the table of mean±sd over seeds, and the benchmark's targets read off it."""

from __future__ import annotations

import json

import pytest

from atn_model import seed_table
from atn_model.table import AblationTable
from tests.fixtures.training import val_shards


def _row(key, rmse_test, fails, comma_rmse=None):
    row = {
        "key": key,
        "name": key.upper(),
        "sim": {
            "rmse_deg": [1.0, rmse_test],
            "mce_deg": [0.1, 0.2],
            "closed_loop_failures_per_10km": fails,
            "recorded_failures_per_10km": [0.0, 0.0],
        },
    }
    if comma_rmse is not None:
        row["comma"] = {
            "rmse_deg": [2.0, comma_rmse],
            "mce_deg": [0.3, 0.4],
            "recorded_failures_per_10km": [1.0, 3.0],
        }
    return row


def _table(nv, atn, const=3.0, fails_nv=(0.0, 4.0, 8.0), fails_atn=(0.0, 2.0, 10.0)):
    return AblationTable.from_dict(_table_json(nv, atn, const, fails_nv, fails_atn))


def _table_json(nv, atn, const=3.0, fails_nv=(0.0, 4.0, 8.0), fails_atn=(0.0, 2.0, 10.0)):
    """One seed's table.json as `ablate` writes it."""
    return {
        "columns": {"sim": "s", "comma": "c"},
        "rows": [
            _row("constant", const, [100.0, 200.0, 300.0], 4.0),
            _row("nvidia", nv, list(fails_nv), 3.5),
            _row("base", atn, list(fails_atn), 3.0),
        ],
        "settings": {
            "prev_steering": "x",
            "training": "1 epochs, 16 samples/epoch, batch 8, seed 0",
            "closed_loop_km": 5.0,
            "pretrained": {},
            "init_from": None,
            "freeze_segnet": False,
        },
        "paper": {},
        "order": [],
    }


def test_cells_are_means_with_sample_spread_and_the_seeds_kept():
    table = seed_table.combine([_table(2.0, 1.0), _table(2.2, 1.4), _table(1.8, 1.2)], [0, 1, 2])
    base = table.rows[2].get("sim")["rmse_deg"]
    assert base["mean"][1] == pytest.approx(1.2) and base["sd"][1] == pytest.approx(0.2)
    assert base["seeds"] == [[1.0, 1.0], [1.0, 1.4], [1.0, 1.2]]
    assert table.rows[1].get("sim")["rmse_deg"]["sd"][0] == 0.0
    md = seed_table.markdown(table)
    assert "| BASE | 1.00±0.00 / 1.20±0.20 |" in md
    assert "Mean±sd over seeds 0, 1, 2" in md and "one failure is 2 per 10 km" in md
    held = json.loads(json.dumps(table.to_dict()))  # table.json holds it as it is
    assert list(held) == ["seeds", "columns", "rows", "settings", "paper", "per_seed", "targets"]
    assert held["settings"]["training"] == "1 epochs, 16 samples/epoch, batch 8"


def test_a_table_reads_back_as_written():
    written = _table_json(2.0, 1.0)
    assert json.dumps(AblationTable.from_dict(written).to_dict()) == json.dumps(written)


def test_targets_are_checked_on_the_means():
    met = {
        t["target"]: t["met"]
        for t in seed_table.targets(
            seed_table.combine([_table(2.0, 1.2), _table(2.0, 1.8)], [0, 1])
        )
    }
    assert met["ATN sim test RMSE <= 0.7 x NVIDIA's"] is False  # 1.5 / 2.0 = 0.75
    assert met["ATN closed-loop failures on suburb <= NVIDIA's"] is True
    assert met["ATN closed-loop failures on mountain <= NVIDIA's"] is False
    assert met["nvidia beats the constant on comma test RMSE"] is True
    assert "ATN closed-loop failures on desert <= NVIDIA's" not in met
    better = seed_table.targets(seed_table.combine([_table(2.0, 1.2), _table(2.0, 1.4)], [0, 1]))
    assert better[0]["met"] is True and better[0]["figures"] == "1.30 / 2.00 deg = 0.65"


def test_one_table_per_seed_is_needed():
    with pytest.raises(ValueError):
        seed_table.combine([_table(2.0, 1.0)], [0, 1])


def test_cli_ablate_over_two_seeds(train_data, tmp_path, run_cli):
    out = tmp_path / "bench"
    val = val_shards(tmp_path / "val")
    args = ["-q", "ablate", "--sim", train_data["sim"], "--rows", "nvidia", "--epochs", "1"]
    args += ["--batch-size", "8", "--samples-per-epoch", "16", "--closed-loop-km", "0.02"]
    res = run_cli(*args, "--seeds", "3,4", "--out", out, "--val", val)
    assert res.code == 0, res.err
    _check_validation(out, val, res.out)
    table = json.loads((out / "table.json").read_text())
    assert table["seeds"] == [3, 4] and [r["key"] for r in table["rows"]] == ["constant", "nvidia"]
    for s in (3, 4):
        one = json.loads((out / f"seed-{s}" / "table.json").read_text())
        assert f"seed {s}" in one["settings"]["training"]
    per_seed = table["rows"][1]["sim"]["rmse_deg"]["seeds"]
    assert len(per_seed) == 2 and per_seed[0] != per_seed[1]  # two trainings, not one twice
    assert "±" in (out / "table.md").read_text() and "Targets" in res.out
    beats = next(t for t in table["targets"] if t["target"].startswith("nvidia beats"))
    assert beats["interval"]["seeds"] == 2 and beats["interval"]["drives"] >= 1
    assert "95% paired bootstrap of nvidia / constant" in (out / "table.md").read_text()
    assert "seed" not in table["settings"]["training"]  # one line for all: the seeds are above
    assert run_cli("ablate", "--sim", train_data["sim"], "--seeds", "1,1").code == 2
    assert run_cli("ablate", "--sim", train_data["sim"], "--preset", "huge").code == 2


def _check_validation(out, val, printed: str) -> None:
    """Each seed's rows scored on the validation shards, closed loop on roads of seed + 500
    (never a test seed's), the constant steering the sim train mean; their mean in the table
    and its Validation section, and no target made of them."""
    table = json.loads((out / "table.json").read_text())
    assert table["columns"]["val"] == str(val)
    for s in (3, 4):
        one = json.loads((out / f"seed-{s}" / "table.json").read_text())
        for row in one["rows"]:
            cell = row["val"]
            assert len(cell["rmse_deg"]) == 1 and cell["rmse_deg"][0] > 0
            assert set(cell["test_drives"]["clips"]) == {"suburb-val-1", "mountain-val-1"}
        for key in ("constant", "nvidia"):
            rep = json.loads((out / f"seed-{s}/runs/sim/{key}/ablate-eval-val.json").read_text())
            assert rep["ablate_key"]["seed"] == s + 500
            assert rep["ablate_key"]["shards"] == str(val)
        test_rep = json.loads((out / f"seed-{s}/runs/sim/nvidia/ablate-eval-test.json").read_text())
        assert test_rep["ablate_key"]["seed"] == s  # the test's own file and seed, kept apart
        const = next(r for r in one["rows"] if r["key"] == "constant")
        assert const["val"]["rmse_deg"][0] > 0
    nv = next(r for r in table["rows"] if r["key"] == "nvidia")
    assert len(nv["val"]["rmse_deg"]["seeds"]) == 2
    assert "Validation (" in printed and "| NVIDIA |" in printed.split("Validation (")[1]
    assert not any("val" in t["target"] for t in table["targets"])


def test_ablate_refuses_validation_without_simulator_shards(train_data, tmp_path, run_cli):
    res = run_cli("ablate", "--comma", train_data["comma"], "--val", train_data["sim"])
    assert res.code == 2 and "--val scores the simulator rows" in res.err


def test_validation_offline_only_scores_no_closed_loop(train_data, tmp_path, run_cli):
    """`--val-closed-loop-km 0`: the validation figures without driving; the test's closed
    loop as asked."""
    out, val = tmp_path / "abl", val_shards(tmp_path / "val")
    args = ["-q", "ablate", "--sim", train_data["sim"], "--rows", "nvidia", "--epochs", "1"]
    args += ["--batch-size", "8", "--samples-per-epoch", "16", "--closed-loop-km", "0.02"]
    res = run_cli(*args, "--out", out, "--val", val, "--val-closed-loop-km", "0")
    assert res.code == 0, res.err
    table = json.loads((out / "table.json").read_text())
    for row in table["rows"]:
        assert row["val"]["closed_loop_failures_per_10km"] == [None, None, None]
        assert row["val"]["rmse_deg"][0] > 0
        assert all(v is not None for v in row["sim"]["closed_loop_failures_per_10km"])
    assert "| NVIDIA | " in res.out.split("Validation (")[1]
    assert run_cli(*args, "--out", out, "--val", val, "--val-closed-loop-km", "-1").code == 2
