"""A training run folder (docs/interfaces.md, "Training run") in Rerun: the per-epoch curves of
metrics.json, the config, and the predictions evaluation logged back (MCAP sidecars holding
`/model/steering`, one per clip, under RUN/predictions/), placed on the clips they belong to,
with those clips' frames from the shards they were scored on when that folder is at hand."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import rerun as rr

from atn_data.errors import BadInputError
from atn_data.reader import RecordingReader
from atn_data.run_folder import RunFolder
from atn_data.view import entities as ent
from atn_data.view.context import ViewContext
from atn_data.view.inputs import is_shards
from atn_data.view.recording import clip_id_of, log_recording
from atn_data.view.shards import log_shards

# Bookkeeping fields of an epoch record, not curves.
NOT_CURVES = frozenset({"epoch", "samples", "batches", "seconds", "step", "steps"})


def run_root(run: Path) -> str:
    return f"/{ent.RUN}/{ent.part(run.name)}"


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise BadInputError(path, f"cannot read ({exc})") from exc


def epochs(run: Path) -> list[dict[str, Any]]:
    """The epoch records of metrics.json (`{"epochs": [...]}`); none before the first epoch."""
    path = RunFolder(run).metrics
    if not path.exists():
        return []
    data = _read_json(path)
    records = data.get("epochs") if isinstance(data, dict) else None
    if not isinstance(records, list) or not all(isinstance(r, dict) for r in records):
        raise BadInputError(path, 'expected {"epochs": [ {...}, ... ]}')
    return records


def curve_group(name: str) -> str:
    """Which plot a curve goes on: losses together, learning rate apart, other metrics."""
    if name.endswith("loss"):
        return "loss"
    if name in ("lr", "learning_rate"):
        return "learning_rate"
    return "metrics"


def curve_groups(records: list[dict[str, Any]]) -> list[str]:
    names = {k for r in records for k, v in r.items() if _is_number(v) and k not in NOT_CURVES}
    return sorted({curve_group(n) for n in names})


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def predictions(run: Path) -> list[Path]:
    """Prediction sidecars anywhere in the run folder."""
    return sorted(p for p in run.rglob("*.mcap") if not p.name.startswith("."))


def sidecar_source(sidecar: Path, run: Path) -> tuple[str, Path | None]:
    """The clip of a predictions sidecar and the shards folder it was scored on, when that
    folder still exists (evaluation records it in the provenance parameters)."""
    with RecordingReader(sidecar, require_camera=False) as reader:
        clip = clip_id_of(reader)
        prov = reader.provenance()
    given = (prov.parameters or {}).get("shards") if prov is not None else None
    if not given:
        return clip, None
    for candidate in (Path(given), run.parent / given):
        if is_shards(candidate):
            return clip, candidate
    return clip, None


def linked_shards(run: Path) -> dict[Path, set[str]]:
    """Shards folder -> clips with predictions in this run: the frames to show them on."""
    out: dict[Path, set[str]] = {}
    for sidecar in predictions(run):
        clip, shards = sidecar_source(sidecar, run)
        if shards is not None:
            out.setdefault(shards.resolve(), set()).add(clip)
    return out


def log_curves(ctx: ViewContext, run: Path, records: list[dict[str, Any]]) -> None:
    """Each numeric field of each epoch record on the `epoch` timeline."""
    root = run_root(run)
    for i, record in enumerate(records):
        epoch = int(record.get("epoch", i))
        ctx.rec.set_time(ent.EPOCH, sequence=epoch)
        for name, value in sorted(record.items()):
            if name in NOT_CURVES or not _is_number(value) or value != value:
                continue
            entity = f"{root}/{ent.part(curve_group(name))}/{ent.part(name)}"
            ctx.rec.log(entity, rr.Scalars(float(value)))
    ctx.rec.reset_time()


def _config_document(run: Path) -> rr.TextDocument:
    folder = RunFolder(run)
    text = json.dumps(_read_json(folder.config), indent=2, sort_keys=True)
    extra = f"\n\nTraining log: `{folder.train_rrd}`" if folder.train_rrd.exists() else ""
    return rr.TextDocument(
        f"# run {run.name}\n\n```json\n{text}\n```{extra}", media_type="text/markdown"
    )


def log_run(ctx: ViewContext, run: str | Path) -> None:
    """Curves, config and predictions of one training run."""
    run = Path(run)
    root = run_root(run)
    ctx.static_once(f"{root}/config", lambda: _config_document(run))
    log_curves(ctx, run, epochs(run))
    for shards, clips in linked_shards(run).items():
        missing = {c for c in clips if not (c in ctx.clips and ctx.clips[c].camera_times)}
        if missing:
            log_shards(ctx, shards, only=missing)
    for sidecar in predictions(run):
        log_recording(ctx, sidecar, label=f"{run.name}: {sidecar.name}")
