"""Table 1 as `ablate` writes it: the paper's figures, the row and column names, the notes and
the header both layouts share (one seed's table in `atn_model.ablate`, the mean over seeds in
`atn_model.seed_table`), and the tables themselves as types that serialise to table.json.

No torch here: the CLI prints a table without loading the networks.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

# The floor of every column: the train split's mean steering, always the table's first row.
CONSTANT_KEY, CONSTANT_NAME = "constant", "Constant (train mean)"
# Table 1's columns, in its order: the simulation (`sim`) and the real-world data set (`comma`,
# the paper's Comma.ai; any real vehicle's recordings), with their names in the notes.
COLUMNS = ("sim", "comma")
COLUMN_NAMES = {"sim": "Simulator", "comma": "Real-vehicle"}
HEADER_LABELS = {"sim": "Sim", "comma": "Comma"}  # the header's, short as the paper's
# Validation: the simulator rows scored on drives of other roads of the test kinds (`ablate
# --val`), each figure a list of one (its test split) or one per closed-loop track. Not a
# column of Table 1: what the benchmark's settings are chosen on, so that the test stays unseen.
VAL = "val"
# The cells of a column that hold numbers (lists: train/test, or one per closed-loop track).
FIELDS = {
    "sim": ("rmse_deg", "mce_deg", "closed_loop_failures_per_10km"),
    "comma": ("rmse_deg", "mce_deg", "recorded_failures_per_10km"),
    VAL: ("rmse_deg", "mce_deg", "closed_loop_failures_per_10km"),
}

# The paper's Table 1, for the comparison printed under ours: (rmse train, test), (mce train,
# test), fails (desert, suburb, mountain) for the simulator; same with one fail value for Comma.
PAPER = {
    "nvidia": ((1.78, 2.67), (0.53, 0.68), (1.2, 5.0, 12.3), (4.67, 7.34), (2.01, 2.33), 18.3),
    "no-seg": ((1.49, 2.26), (0.44, 0.50), (0.4, 3.2, 7.6), (3.95, 6.01), (1.66, 1.92), 10.9),
    "no-lstm": ((1.09, 1.44), (0.37, 0.45), (0, 2.1, 3.8), (2.89, 3.95), (1.01, 1.20), 5.6),
    "no-flow": ((1.03, 1.30), (0.26, 0.37), (0, 1.6, 3.3), (2.75, 3.72), (0.92, 1.08), 4.9),
    "no-kinematics": ((1.13, 1.32), (0.33, 0.45), (0, 1.9, 4.1), (3.04, 4.45), (1.05, 1.31), 5.2),
    "base": ((0.98, 1.23), (0.23, 0.32), (0, 1.1, 2.6), (2.56, 3.43), (0.82, 0.97), 4.3),
    "vgg": ((0.92, 1.13), (0.21, 0.29), (0, 1.0, 2.4), (2.37, 3.24), (0.71, 0.82), 3.7),
    "resnet": ((0.88, 1.09), (0.20, 0.27), (0, 0.9, 2.3), (2.23, 3.12), (0.65, 0.77), 3.4),
}


@dataclass
class Settings:
    """How the table's rows were trained and scored, in words and numbers."""

    prev_steering: str = ""
    training: str = ""
    closed_loop_km: float | None = None
    pretrained: dict[str, str | None] = field(default_factory=dict)
    init_from: str | None = None
    freeze_segnet: bool = False
    seg_mix: str | None = None
    seg_mix_weight: float | None = None

    def to_dict(self) -> dict[str, Any]:
        out = {
            "prev_steering": self.prev_steering,
            "training": self.training,
            "closed_loop_km": self.closed_loop_km,
            "pretrained": self.pretrained,
            "init_from": self.init_from,
            "freeze_segnet": self.freeze_segnet,
        }
        if self.seg_mix:  # a table without reads back as tables before the option were written
            out.update(seg_mix=self.seg_mix, seg_mix_weight=self.seg_mix_weight)
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Settings:
        known = cls.__dataclass_fields__
        return cls(**{k: v for k, v in data.items() if k in known})


@dataclass
class Row:
    """One network's cells, by column (None: not run on that column's data)."""

    key: str
    name: str
    cells: dict[str, dict[str, Any] | None] = field(default_factory=dict)

    def get(self, column: str) -> dict[str, Any] | None:
        return self.cells.get(column)

    def to_dict(self) -> dict[str, Any]:
        return {"key": self.key, "name": self.name, **self.cells}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Row:
        cells = {c: data[c] for c in (*COLUMNS, VAL) if c in data}
        return cls(data["key"], data["name"], cells)


@dataclass
class AblationTable:
    """One seed's Table 1 (`ablate`): the data of each column, a row per network, the
    settings, the paper's figures of the rows and how our test-RMSE ranking compares."""

    columns: dict[str, str]
    rows: list[Row]
    settings: Settings
    paper: dict[str, Any]
    order: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {
            "columns": self.columns,
            "rows": [r.to_dict() for r in self.rows],
            "settings": self.settings.to_dict(),
            "paper": self.paper,
            "order": self.order,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> AblationTable:
        return cls(
            columns=dict(data["columns"]),
            rows=[Row.from_dict(r) for r in data["rows"]],
            settings=Settings.from_dict(data.get("settings", {})),
            paper=dict(data.get("paper", {})),
            order=list(data.get("order", [])),
        )


@dataclass
class SeedTable:
    """Table 1 over several seeds (`seed_table.combine`): each cell's mean, sample sd and the
    seeds' values, the settings less the seed, and the benchmark's targets on the means."""

    seeds: list[int]
    columns: dict[str, str]
    rows: list[Row]
    settings: Settings
    paper: dict[str, Any]
    per_seed: list[str]
    targets: list[dict[str, Any]] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {
            "seeds": self.seeds,
            "columns": self.columns,
            "rows": [r.to_dict() for r in self.rows],
            "settings": self.settings.to_dict(),
            "paper": self.paper,
            "per_seed": self.per_seed,
            "targets": self.targets,
        }


def header(columns: dict[str, str], first: str) -> list[str]:
    """The table's first two markdown lines: `first`, then three cells per column present."""
    head, rule = f"| {first} |", "|---|"
    for c in COLUMNS:
        if c in columns:
            label = HEADER_LABELS[c]
            head += f" {label} RMSE | {label} MCE | {label} Fail/10km |"
            rule += "---|---|---|"
    return [head, rule]


def closed_loop_note(columns: dict[str, str], settings: Settings) -> list[str]:
    """How far each closed-loop figure was driven, so one failure's weight is plain."""
    km = settings.closed_loop_km
    if "sim" not in columns or not km:
        return []
    return [
        f"Closed loop: {km:g} km per track and row at the data's frame rate; one failure is "
        f"{10 / km:g} per 10 km."
    ]


def init_note(settings: Settings) -> list[str]:
    """Where the ATN rows' weights started, when not from scratch, and what SegNet trained on."""
    src, notes = settings.init_from, []
    if src:
        frozen = " SegNet is held as loaded (--freeze-segnet)." if settings.freeze_segnet else ""
        notes.append(
            f"ATN rows start from the SegNet and backbone of {src} (`atn-data pretrain`, as the "
            f"paper pretrains SegNet before fine-tuning); NVIDIA from scratch.{frozen}"
        )
    if settings.seg_mix:
        notes.append(
            f"ATN rows with SegNet mix the frames of {settings.seg_mix} into every step "
            f"(--seg-mix, cross-entropy weight {settings.seg_mix_weight:g})."
        )
    return notes


def val_lines(rows: list[Row], columns: dict[str, str], cell_text) -> list[str]:
    """The Validation section: each row's validation RMSE and closed-loop failures, written by
    `cell_text(cell, name, digits)` (one seed's figures or the mean±sd); [] without --val."""
    if VAL not in columns:
        return []
    lines = [
        "",
        f"Validation ({columns[VAL]}: other roads of the test kinds; what settings are "
        "chosen on, never the test drives):",
        "",
        "| row | val RMSE | val MCE | val fail/10km desert / suburb / mountain |",
        "|---|---|---|---|",
    ]
    for row in rows:
        cell = row.get(VAL)
        if cell:
            figures = (cell_text(cell, n, d) for n, d in zip(FIELDS[VAL], (2, 2, 1), strict=True))
            lines.append(f"| {row.name} | " + " | ".join(figures) + " |")
    return [*lines, ""]
