"""The paper's Table 1 in one command: train and evaluate NVIDIA's baseline and the ATN with
each auxiliary task removed and with each backbone, on simulator shards and/or Comma shards,
and write the table (markdown and JSON) laid out as the paper's.

Columns: simulator (RMSE and MCE train / test, closed-loop failures per 10 km on desert /
suburb / mountain) and Comma, the real-vehicle column (RMSE and MCE train / test, failures per
10 km by the recorded-data rule); `column_of` says which a shard set fills, by the kinds of its
recordings. A row whose run folder is already complete is reused, so an interrupted ablation
continues where it stopped.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

from atn_data.errors import BadInputError
from atn_data.progress import NO_PROGRESS, Progress
from atn_data.run_folder import RunFolder, RunRecord
from atn_data.shard_set import ShardSet
from atn_data.source_kinds import is_simulated
from atn_model import bootstrap, reproducibility
from atn_model import checkpoint as ckpt
from atn_model.config import PRESETS as PRESETS  # re-exported: the rows, AblateConfig and the
from atn_model.config import ROW_KEYS as ROW_KEYS  # presets live in atn_model.config, which
from atn_model.config import (
    ROWS,
    SIM_TRACKS,
    AblateConfig,
    EvalConfig,
    ModelConfig,
    Row,
    TrainConfig,
    model_config_of_run,
)
from atn_model.config import AblatePreset as AblatePreset  # the CLI reads without torch
from atn_model.evaluate import ConstantReport, EvalReport, evaluate, evaluate_constant
from atn_model.table import (
    COLUMN_NAMES,
    COLUMNS,
    CONSTANT_KEY,
    CONSTANT_NAME,
    PAPER,
    VAL,
    AblationTable,
    SeedTable,
    Settings,
    closed_loop_note,
    header,
    init_note,
    val_lines,
)
from atn_model.table import Row as TableRow
from atn_model.train import side_cameras, train


def column_of(shards: Path | ShardSet) -> str:
    """Which Table 1 column shards belong to, by the kinds of their recordings: a simulator's
    go to the simulation column (`sim`), a real vehicle's to the real-world one (`comma`, the
    paper's Comma.ai dataset). Shards of kinds this tool does not know go by steering frame
    (road-wheel angles: the simulator's)."""
    data = ShardSet.of(shards)
    kinds = data.source_kinds()
    simulated = {is_simulated(k) for k in kinds} - {None}
    if len(simulated) > 1:
        raise BadInputError(
            data.root, f"shards mix simulator and real-vehicle recordings ({', '.join(kinds)})"
        )
    if simulated:
        return "sim" if simulated.pop() else "comma"
    frame = data.steering_frame()
    if frame == "road_wheel":
        return "sim"
    if frame == "steering_wheel":
        return "comma"
    raise BadInputError(data.root, f"unknown steering frame {frame!r}")


def _complete(run: Path, epochs: int) -> bool:
    try:
        record = RunRecord.read(run)
    except BadInputError:
        return False
    return bool(record.weights) and record.epochs_done >= epochs


def _check_reusable(run: Path, shards: ShardSet, model: ModelConfig, tcfg: TrainConfig) -> None:
    """A finished row is reused only if it was trained with the side-camera correction, the
    initial weights and the flow asked now."""
    record = RunRecord.read(run)
    stored = record.side_cameras_deg
    asked = side_cameras(shards, tcfg).deg
    if abs(float(stored) - asked) > 1e-9:
        raise BadInputError(
            run,
            f"trained with side cameras {stored:g} deg, asked {asked:g}: pick another --out "
            "or pass --side-cameras to match",
        )
    had_init, want_init = record.train.get("init_from"), tcfg.init_from
    if model.model == "atn" and (had_init or None) != (want_init or None):
        raise BadInputError(
            run,
            f"trained from {had_init or 'scratch'}, asked {want_init or 'scratch'}: pick "
            "another --out or pass the same --init-from",
        )
    had_frozen = bool(record.train.get("freeze_segnet"))
    if had_frozen != tcfg.freeze_segnet:
        raise BadInputError(
            run,
            f"trained with SegNet {'frozen' if had_frozen else 'fine-tuned'}, asked "
            f"{'frozen' if tcfg.freeze_segnet else 'fine-tuned'}: pick another --out or "
            f"{'pass' if had_frozen else 'leave out'} --freeze-segnet",
        )
    _check_same_mix(run, record, tcfg)
    had, want = _flow_kind(model_config_of_run(record.model)), _flow_kind(model)
    if want is not None and had != want:
        raise BadInputError(
            run,
            f"trained with {had} flow, asked {want}: pick another --out or pass "
            f"{'--flow-raw' if had == 'raw' else 'no --flow-raw'} to match",
        )


def _check_same_mix(run: Path, record: RunRecord, tcfg: TrainConfig) -> None:
    """A finished row is reused only if it mixed in the same segmentation set (the same bytes),
    with the same weight and batch, or none when none is asked."""
    had = record.raw.get("seg_mix")
    if not tcfg.seg_mix or tcfg.seg_mix_weight == 0:
        if had and had.get("weight"):
            raise BadInputError(
                run, f"trained mixing in {had['set']}, asked no --seg-mix: pick another --out"
            )
        return
    from atn_model import pretrain, seg_mix

    path = seg_mix.set_file(tcfg.seg_mix).resolve()
    asked = {"set": str(path), "weight": tcfg.seg_mix_weight, "batch": tcfg.seg_mix_batch}
    stored = {k: (had or {}).get(k) for k in asked}
    if stored != asked or had.get("sha256") != pretrain.file_sha256(path):
        what = f"mixing in {had['set']} (weight {had['weight']:g})" if had else "no --seg-mix"
        raise BadInputError(
            run,
            f"trained with {what}, asked {path} (weight {tcfg.seg_mix_weight:g}): pick another "
            "--out or pass the same --seg-mix",
        )


def _flow_kind(model: ModelConfig) -> str | None:
    """How an ATN's flow reaches its CNN: stabilised or raw; None without flow."""
    if model.model != "atn" or model.flow == "none":
        return None
    return "stabilised" if model.flow_stabilise else "raw"


def row_model(row: Row, acfg: AblateConfig) -> ModelConfig:
    """The network a row trains under this ablation's settings."""
    return replace(row.model, flow_stabilise=acfg.flow_stabilise)


def _train_row(
    row: Row, shards: ShardSet, run: Path, acfg: AblateConfig, progress: Progress, log: Callable
) -> None:
    model = row_model(row, acfg)
    tcfg = replace(acfg.train)
    if row.model.model == "atn" and acfg.init_from:
        tcfg.init_from = acfg.init_from
        tcfg.freeze_segnet = acfg.freeze_segnet and row.model.seg
    if row.model.model == "atn" and row.model.seg and acfg.seg_mix:
        tcfg.seg_mix = acfg.seg_mix
    if _complete(run, acfg.train.epochs):
        _check_reusable(run, shards, model, tcfg)
        log(f"{row.name}: reusing {run}")
        return
    if row.model.model == "atn" and row.model.backbone in ("vgg", "resnet") and acfg.pretrained:
        tcfg.pretrained = acfg.pretrained.get(row.model.backbone)
    resume = RunFolder(run).last.exists()
    log(f"{row.name}: training into {run}" + (" (resuming)" if resume else ""))
    train(shards, run, model, tcfg, resume=resume, progress=progress, log=log)


def _eval_row(
    run: Path,
    shards: ShardSet,
    split: str,
    closed: bool,
    acfg: AblateConfig,
    progress: Progress,
    name: str | None = None,
    seed: int | None = None,
) -> EvalReport:
    """A run's report on a split, reused while weights, data and settings hold; `name` and
    `seed` for the validation shards (their own file, their own closed-loop roads)."""
    path = run / f"ablate-eval-{name or split}.json"
    seed = acfg.train.seed if seed is None else seed
    key = {
        "split": split,
        "closed_loop": closed,
        "closed_loop_km": acfg.closed_loop_km,
        "seed": seed,
        "shards": str(shards.root),
        "weights": RunRecord.read(run).weights,
    }
    previous = _load_json(path)
    if previous is not None and previous.get("ablate_key") == key:
        return EvalReport.from_dict(previous)  # same weights, data, settings: the same scores
    ecfg = EvalConfig(
        split=split,
        closed_loop=closed,
        closed_loop_km=acfg.closed_loop_km,
        log_predictions=split == "test",
        workers=acfg.eval_workers,
        seed=seed,
        segmentation_frames=EvalConfig().segmentation_frames if split == "test" else 0,
    )
    return evaluate(run, shards, ecfg, out=path, progress=progress, extra={"ablate_key": key})


def _load_json(path: Path) -> dict[str, Any] | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _cell(report: EvalReport | ConstantReport) -> tuple[float | None, float | None, float | None]:
    o = report.recorded["overall"]
    return o["rmse_deg"], o["mce_deg"], o["failures_per_10km"]


def _eval_constant(
    folder: Path,
    shards: ShardSet,
    split: str,
    closed: bool,
    acfg: AblateConfig,
    name: str | None = None,
    seed: int | None = None,
    mean_of: ShardSet | None = None,
) -> ConstantReport:
    """The constant predictor's report on a split, reused while data and settings hold; on
    validation shards (`name`, `seed`) it steers the mean of `mean_of`'s train split."""
    path = folder / f"ablate-eval-{name or split}.json"
    seed = acfg.train.seed if seed is None else seed
    hz = (mean_of or shards).frame_rate_hz("train") or 10.0
    key = {"split": split, "closed_loop": closed, "closed_loop_km": acfg.closed_loop_km}
    key.update({"seed": seed, "shards": str(shards.root), "control_hz": hz})
    if mean_of is not None:
        key["mean_of"] = str(mean_of.root)
    previous = _load_json(path)
    if previous is not None and previous.get("ablate_key") == key:
        return ConstantReport.from_dict(previous)
    ecfg = EvalConfig(split=split, closed_loop=closed, closed_loop_km=acfg.closed_loop_km)
    ecfg.seed = seed
    report = evaluate_constant(shards, ecfg, hz, mean_of=mean_of)
    report.extra["ablate_key"] = key
    folder.mkdir(parents=True, exist_ok=True)
    ckpt.write_json(path, report.to_dict())
    return report


def _entry(
    train_rep: EvalReport | ConstantReport, test_rep: EvalReport | ConstantReport, column: str
) -> dict[str, Any]:
    """A row's cells from its train and test evaluation reports."""
    tr, te = _cell(train_rep), _cell(test_rep)
    entry: dict[str, Any] = {
        "rmse_deg": [tr[0], te[0]],
        "mce_deg": [tr[1], te[1]],
        "recorded_failures_per_10km": [tr[2], te[2]],
        "steering_frame": test_rep.steering_frame,
        # per test drive, for the seed table's bootstrap intervals
        "test_drives": bootstrap.drives_of(test_rep.recorded.get("per_clip") or {}),
    }
    if column == "sim":
        loop = test_rep.closed_loop or {}
        entry["closed_loop_failures_per_10km"] = [
            (loop.get(t) or {}).get("failures_per_10km") for t in SIM_TRACKS
        ]
    return entry


def _val_entry(rep: EvalReport | ConstantReport) -> dict[str, Any]:
    """A row's validation cells: its figures on the validation shards' test split."""
    rmse, mce, _ = _cell(rep)
    loop = rep.closed_loop or {}
    return {
        "rmse_deg": [rmse],
        "mce_deg": [mce],
        "closed_loop_failures_per_10km": [
            (loop.get(t) or {}).get("failures_per_10km") for t in SIM_TRACKS
        ],
        "test_drives": bootstrap.drives_of(rep.recorded.get("per_clip") or {}),
    }


def val_seed(seed: int) -> int:
    """The closed-loop seed of validation: the roads `sample` drives its validation drives on
    (its seed + `VAL_ROAD_OFFSET`), never a test seed's."""
    from atn_sim.sample import VAL_ROAD_OFFSET

    return seed + VAL_ROAD_OFFSET


def run_val(acfg: AblateConfig, progress: Progress, log: Callable) -> dict[str, dict[str, Any]]:
    """The simulator rows, trained by `run_column`, scored on the validation shards (all of
    them test) and closed loop on validation roads; the constant steers the sim train mean."""
    assert acfg.val is not None and acfg.sim is not None
    val, sim = ShardSet.of(acfg.val), ShardSet.of(acfg.sim)
    seed = val_seed(acfg.train.seed)
    km = acfg.closed_loop_km if acfg.val_closed_loop_km is None else acfg.val_closed_loop_km
    vcfg, closed = replace(acfg, closed_loop_km=km), km > 0
    folder = acfg.out / "runs" / "sim" / CONSTANT_KEY
    results = {
        CONSTANT_KEY: _val_entry(
            _eval_constant(folder, val, "test", closed, vcfg, VAL, seed, mean_of=sim)
        )
    }
    for row in ROWS:
        if row.key in acfg.rows:
            run = acfg.out / "runs" / "sim" / row.key
            log(f"{row.name}: validation on {val.root}")
            rep = _eval_row(run, val, "test", closed, vcfg, progress, VAL, seed)
            results[row.key] = _val_entry(rep)
    return results


def run_column(
    column: str, shards: Path | ShardSet, acfg: AblateConfig, progress: Progress, log: Callable
) -> dict[str, dict[str, Any]]:
    """Train and evaluate every selected row on one dataset, after the constant predictor."""
    shards = ShardSet.of(shards)
    folder = acfg.out / "runs" / column / CONSTANT_KEY
    test_rep = _eval_constant(folder, shards, "test", column == "sim", acfg)
    constant = _entry(_eval_constant(folder, shards, "train", False, acfg), test_rep, column)
    results = {CONSTANT_KEY: {**constant, "steering_deg": test_rep.steering_deg}}
    for row in ROWS:
        if row.key not in acfg.rows:
            continue
        run = acfg.out / "runs" / column / row.key
        _train_row(row, shards, run, acfg, progress, log)
        train_rep = _eval_row(run, shards, "train", False, acfg, progress)
        test_rep = _eval_row(run, shards, "test", column == "sim", acfg, progress)
        entry = {"run": str(run), **_entry(train_rep, test_rep, column)}
        entry["prev_steering"] = test_rep.prev_steering
        record = RunRecord.read(run)
        entry["pretrained"] = record.pretrained_source
        entry["params"] = record.params
        entry["side_cameras_deg"] = record.side_cameras_deg
        flow = _flow_kind(model_config_of_run(record.model))
        if flow is not None:
            entry["flow"] = flow
        results[row.key] = entry
    return results


def _fmt(v: float | None, digits: int = 2) -> str:
    return "n/a" if v is None else f"{v:.{digits}f}"


def _pair(vals: list[float | None]) -> str:
    return " / ".join(_fmt(v) for v in vals)


def _fails(vals: list[float | None]) -> str:
    return " / ".join(_fmt(v, 1) for v in vals)


def markdown(table: AblationTable) -> str:
    """Table 1's layout: one row per network, simulator and Comma columns."""
    cols = table.columns
    lines = header(cols, "Networks with Auxiliary Tasks")
    for row in table.rows:
        line = f"| {row.name} |"
        if "sim" in cols:
            s = row.get("sim")
            line += (
                f" {_pair(s['rmse_deg'])} | {_pair(s['mce_deg'])} | "
                f"{_fails(s['closed_loop_failures_per_10km'])} |"
                if s
                else " | | |"
            )
        if "comma" in cols:
            c = row.get("comma")
            line += (
                f" {_pair(c['rmse_deg'])} | {_pair(c['mce_deg'])} | "
                f"{_fmt(c['recorded_failures_per_10km'][1], 1)} |"
                if c
                else " | | |"
            )
        lines.append(line)
    notes = [
        "",
        "RMSE and MCE in degrees, train / test; simulator failures per 10 km closed loop on "
        "desert / suburb / mountain; Comma failures per 10 km by the recorded-data rule "
        "(10 consecutive predictions > 5 deg off the human), test split.",
        "MCE (mean continuity error): the RMS change of the prediction between successive "
        "frames, the paper's measure of jitter.",
        f"{CONSTANT_NAME}: always steers the train split's mean angle; a model that learnt "
        "nothing from the images scores about this.",
        f"Previous steering: {table.settings.prev_steering}.",
        *closed_loop_note(cols, table.settings),
        *init_note(table.settings),
        f"Training: {table.settings.training}.",
        *_model_notes(table),
        *table.order,
        *val_lines(table.rows, table.columns, _val_text),
    ]
    m = reproducibility.machine()
    notes.append(f"Made on {m['processor']} with torch {m['torch']}: {reproducibility.NOTE}.")
    return "\n".join(lines + notes) + "\n"


def _val_text(cell: dict[str, Any], name: str, digits: int) -> str:
    return " / ".join(_fmt(v, digits) for v in cell[name])


def _model_notes(table: AblationTable) -> list[str]:
    """What the rows trained with beyond the paper's recipe: side cameras, flow, weights."""
    cols, notes = table.columns, []
    for c in cols:
        sides = sorted({r.get(c).get("side_cameras_deg") or 0.0 for r in table.rows if r.get(c)})
        if any(sides):
            notes.append(
                f"{COLUMN_NAMES[c]} rows trained on the side cameras too (steering correction "
                f"{'/'.join(f'{d:g}' for d in sides if d)} deg; evaluation on the centre camera)."
            )
    flows = sorted({r.get(c)["flow"] for r in table.rows for c in cols if _has(r, c, "flow")})
    if flows == ["stabilised"]:
        notes.append(
            "Optical flow: each map's median subtracted before the CNN (the car's own turning "
            "removed; --flow-raw gives the paper's raw flow)."
        )
    elif flows:
        notes.append(f"Optical flow: {' and '.join(flows)} (see each row's run).")
    keys = {r.key for r in table.rows}
    pre = table.settings.pretrained or {}
    scratch = [b for b in ("vgg", "resnet") if b in keys and not pre.get(b)]
    if scratch:
        notes.append(
            f"{' and '.join(scratch)} trained from scratch: no ImageNet weights were given "
            "(--pretrained-vgg / --pretrained-resnet), while the paper fine-tunes them."
        )
    return notes


def _has(row: TableRow, column: str, name: str) -> bool:
    return bool((row.get(column) or {}).get(name))


def _order(rows: list[TableRow], column: str) -> str | None:
    """Rows ranked by test RMSE, ours against the paper's, so differences are plain to see."""
    ranked = [
        r
        for r in rows
        if r.key in PAPER and r.get(column) and r.get(column)["rmse_deg"][1] is not None
    ]
    if len(ranked) < 2:
        return None
    ours = [r.key for r in sorted(ranked, key=lambda r: r.get(column)["rmse_deg"][1])]
    idx = 0 if column == "sim" else 3
    paper = sorted(ours, key=lambda k: PAPER[k][idx][1])
    same = "same as" if ours == paper else "differs from"
    return (
        f"{column} test RMSE order (best first): {', '.join(ours)}; "
        f"{same} the paper's {', '.join(paper)}."
    )


def _settings(acfg: AblateConfig) -> Settings:
    t = acfg.train
    prev = (
        "teacher-forced (human)"
        if t.prev_steering == "teacher"
        else "the model's own within the window"
    )
    return Settings(
        prev_steering=f"training {prev}; evaluation the model's own",
        training=f"{t.epochs} epochs, {t.samples_per_epoch or 'all'} samples/epoch, "
        f"batch {t.batch_size}, seed {t.seed}",
        closed_loop_km=acfg.closed_loop_km,
        pretrained=acfg.pretrained or {},
        init_from=acfg.init_from,
        freeze_segnet=acfg.freeze_segnet,
        seg_mix=_mix_file(acfg),
        seg_mix_weight=t.seg_mix_weight if acfg.seg_mix else None,
    )


def _mix_file(acfg: AblateConfig) -> str | None:
    """The segmentation set file the ATN rows mix in, by absolute path (None: none)."""
    if not acfg.seg_mix:
        return None
    from atn_model import seg_mix

    return str(seg_mix.set_file(acfg.seg_mix).resolve())


def ablate(
    acfg: AblateConfig, progress: Progress = NO_PROGRESS, log: Callable = lambda s: None
) -> AblationTable:
    """Run the selected rows on the given datasets; write table.md and table.json to `out`."""
    if acfg.sim is None and acfg.comma is None:
        raise BadInputError(acfg.out, "give simulator shards (--sim) and/or Comma shards (--comma)")
    if acfg.val is not None and acfg.sim is None:
        raise BadInputError(acfg.val, "--val scores the simulator rows: give --sim too")
    if acfg.seg_mix:  # refused before any row trains, as train refuses it
        from atn_model import seg_mix

        tcfg = replace(acfg.train, seg_mix=acfg.seg_mix, freeze_segnet=acfg.freeze_segnet)
        seg_mix.open_mix(seg_mix.check(ModelConfig(), tcfg))
    columns = {}
    if acfg.sim is not None:
        columns["sim"] = run_column("sim", acfg.sim, acfg, progress, log)
    if acfg.comma is not None:
        columns["comma"] = run_column("comma", acfg.comma, acfg, progress, log)
    if acfg.val is not None:
        columns[VAL] = run_val(acfg, progress, log)
    rows = [
        TableRow(r.key, r.name, {c: columns[c].get(r.key) for c in columns})
        for r in (Row(CONSTANT_KEY, CONSTANT_NAME, ModelConfig()), *ROWS)
        if r.key in (CONSTANT_KEY, *acfg.rows)
    ]
    table = AblationTable(
        columns={
            k: str(v) for k, v in (("sim", acfg.sim), ("comma", acfg.comma), (VAL, acfg.val)) if v
        },
        rows=rows,
        settings=_settings(acfg),
        paper={k: PAPER[k] for k in acfg.rows},
        order=[o for c in columns if c in COLUMNS and (o := _order(rows, c))],
    )
    acfg.out.mkdir(parents=True, exist_ok=True)
    ckpt.write_json(acfg.out / "table.json", table.to_dict())
    ckpt.atomic_write(acfg.out / "table.md", markdown(table).encode())
    return table


def ablate_seeds(
    acfg: AblateConfig,
    seeds: tuple[int, ...],
    progress: Progress = NO_PROGRESS,
    log: Callable = print,
) -> AblationTable | SeedTable:
    """`ablate` once per seed into out/seed-N, then the mean±sd table into out (one seed:
    `ablate` itself, into out)."""
    from atn_model import seed_table

    if len(seeds) == 1:
        return ablate(replace(acfg, train=replace(acfg.train, seed=seeds[0])), progress, log)
    tables = []
    for s in seeds:
        log(f"seed {s}: into {acfg.out / f'seed-{s}'}")
        sub = replace(acfg, out=acfg.out / f"seed-{s}", train=replace(acfg.train, seed=s))
        tables.append(ablate(sub, progress, log))
    table = seed_table.combine(tables, list(seeds))
    ckpt.write_json(acfg.out / "table.json", table.to_dict())
    ckpt.atomic_write(acfg.out / "table.md", seed_table.markdown(table).encode())
    return table
