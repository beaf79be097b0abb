"""Every option that sets a config field defaults to that field's default. The CLI reads it from
the dataclass, kept where `--help` imports it without torch, the simulator or OpenCV
(atn_model.config, CurateConfig, ViewOptions, atn_data.import_options), or from the
ground-floor constant the dataclass reads (drive's --speed, schemas.constants); this guards that
each option names the right field."""

from __future__ import annotations

import pytest
import typer

from atn_data.curate.config import CurateConfig
from atn_data.import_options import ImportOptions
from atn_data.view.context import ViewOptions
from atn_model.config import AblateConfig, EvalConfig, ModelConfig, PretrainConfig, TrainConfig
from atn_sim.udacity.server import DriveConfig
from cli.app import app

COMMANDS = typer.main.get_command(app).commands

# command: [(config, {option's parameter: field})]; a bare name is both.
FIELDS = {
    "train": [
        (ModelConfig(), ("model", "backbone", "flow", "flow_stabilise", "window")),
        (
            TrainConfig(),
            (
                "epochs",
                "batch_size",
                "run_length",
                "lr",
                "seg_weight",
                "flow_weight",
                "prev_steering",
                "samples_per_epoch",
                "augment",
                "workers",
                "device",
                "pretrained",
                "init_from",
                "freeze_segnet",
                "seg_mix",
                "seg_mix_weight",
                "seg_mix_batch",
                {"side_cameras": "side_cameras_deg"},
                "side_offset_m",
                "seed",
            ),
        ),
    ],
    "ablate": [
        (
            TrainConfig(),
            (
                "batch_size",
                "prev_steering",
                "workers",
                "seed",
                {"side_cameras": "side_cameras_deg"},
                "seg_mix_weight",
                "seg_mix_batch",
            ),
        ),
        (AblateConfig(), ("out", "init_from", "freeze_segnet", "seg_mix")),
    ],
    "pretrain": [
        (ModelConfig(), ("backbone", "flow_stabilise")),
        (
            PretrainConfig(),
            (
                "frames",
                {"heldout": "heldout_per_kind"},
                "set_seed",
                "epochs",
                "batch_size",
                "lr",
                {"train_backbone": "backbone"},
                "region_weight",
                "seg_dropout",
                "augment",
                "workers",
                "threads",
                "device",
                "seed",
            ),
        ),
    ],
    "curate": [
        (
            CurateConfig(),
            (
                {"min_speed": "min_speed_mph"},
                "min_segment_s",
                "night_threshold",
                "max_steer_deg",
                "balance",
                "test_fraction",
                "split_by",
                "shard_frames",
                "seed",
                "side_cameras",
            ),
        ),
    ],
    "evaluate": [
        (
            EvalConfig(),
            (
                "split",
                "closed_loop",
                "closed_loop_km",
                "log_predictions",
                {"failure_frames": "failure_run"},
                "workers",
                "device",
                "seed",
                "reliance",
            ),
        ),
    ],
    "import": [
        (
            ImportOptions(),
            (
                "image_format",
                "jpeg_quality",
                "donkey_max_angle_deg",
                "keep_resolution",
                "topics",
                "time_source",
            ),
        )
    ],
    "drive": [(DriveConfig(), ({"speed": "speed_mph"},))],
    "view": [
        (
            ViewOptions(),
            ("topics", {"start": "start_s"}, {"end": "end_s"}, "max_frames", "flow"),
        )
    ],
}
# --no-* switches: off, so the part is on as the config has it.
NEGATED = {
    "train": [
        (
            ModelConfig(),
            (
                {"no_seg": "seg", "no_lstm": "lstm", "no_kinematics": "kinematics"},
                {"no_prev_steering": "prev_steering_input"},
            ),
        )
    ],
    "ablate": [(AblateConfig(), ({"flow_raw": "flow_stabilise"},))],
}


def _pairs(table) -> list:
    return [
        pytest.param(command, config, param, field, id=f"{command}-{param}")
        for command, entries in table.items()
        for config, names in entries
        for name in names
        for param, field in (name.items() if isinstance(name, dict) else [(name, name)])
    ]


def _default(command: str, param: str):
    (found,) = [p for p in COMMANDS[command].params if p.name == param]
    return found.default


@pytest.mark.parametrize(("command", "config", "param", "field"), _pairs(FIELDS))
def test_option_defaults_to_its_config_field(command, config, param, field):
    default, want = _default(command, param), getattr(config, field)
    assert default == want and isinstance(default, type(want))  # a float shown short is a float


@pytest.mark.parametrize(("command", "config", "param", "field"), _pairs(NEGATED))
def test_switch_off_leaves_its_config_field_on(command, config, param, field):
    assert _default(command, param) is False and getattr(config, field) is True
