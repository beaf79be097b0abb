"""Constants more than one part of the project relies on, each defined here once.

Like `schemas` itself this is the ground floor: every package may import it and it imports
nothing of the project, so a recorder, an importer, the window reader and a model can agree on
a number or a name without depending on each other.
"""

from __future__ import annotations

# -- units -----------------------------------------------------------------------------------

MPH_TO_MPS = 0.44704
"""Metres per second in one mile per hour (exact by definition). The project is SI inside;
mph appears only at the edges: Udacity logs and telemetry, the drive server's set speed,
curation's `--min-speed`, the built-in simulator's speed caps."""

MPH_PER_MPS = 1 / MPH_TO_MPS
"""Miles per hour in one metre per second, as the exact inverse of `MPH_TO_MPS`."""

UNITY_MPH_PER_MPS = 2.23693629
"""The factor the Udacity simulator itself multiplies m/s by (CarController.CurrentSpeed),
rounded as it writes it: recordings made to look like the simulator's use this one, not
`MPH_PER_MPS`."""

# -- steering ------------------------------------------------------------------------------

UDACITY_MAX_STEER_DEG = 25.0
"""Road-wheel degrees of the Udacity simulator's normalised steering 1.0 (its
CarController.m_MaximumSteerAngle): its logs and its telemetry protocol scale by it, and the
built-in simulator steers no further."""

# -- steer ratios ----------------------------------------------------------------------------

COMMA_STEER_RATIO = 15.3
"""Steering-wheel degrees per road-wheel degree of comma's Acura ILX 2016, as comma's own viewer
(view_steering_model.py) uses it: the Comma importer divides by it, the built-in simulator's
Comma-form recorder multiplies by it."""

LINCOLN_MKZ_STEER_RATIO = 14.8
"""Steering-wheel degrees per road-wheel degree of the Lincoln MKZ of Udacity's ROS bags
(dbw_mkz_twist_controller's default `steering_ratio`)."""

# -- the built-in sample ----------------------------------------------------------------------

SAMPLE_PRESET_MINUTES = {"demo": 16.0, "benchmark": 61.5}
"""Minutes of driving in each preset of `atn-data sample` (atn_sim.sample.PRESETS holds the
rest of each preset); here so that `sample --help` need not load the simulator."""

# -- cameras ---------------------------------------------------------------------------------

BUILTIN_SIM_SIDE_OFFSET_M = 0.8
"""Lateral mount of the built-in simulator's left and right cameras beside the centre one
(docs/interfaces.md, "Simulator stepping API"): the simulator renders from it, and the window
reader shifts a side view's curb distance by it for recordings with that simulator's sidecar."""

# -- the drive server -----------------------------------------------------------------------

DRIVE_SPEED_MPH = 9.0
"""The speed the drive server holds by default (`atn_sim.udacity.server.DriveConfig`,
`atn-data drive --speed`), in mph as the Udacity simulator's telemetry gives it."""

# -- the segmentation set --------------------------------------------------------------------

SEGMENTATION_SET_FRAMES = 2400
"""Training samples of a segmentation set rendered by default (`atn_sim.segmentation_set`,
`atn_model.config.PretrainConfig.frames`, `atn-data pretrain --frames`)."""

SEGMENTATION_SET_HELDOUT_PER_KIND = 48
"""Held-out samples per kind of road of a segmentation set rendered by default
(`PretrainConfig.heldout_per_kind`, `atn-data pretrain --heldout`)."""

# -- the window reader's samples -------------------------------------------------------------

KINEMATICS_INPUTS = ("accel_mps2", "speed_mps", "heading_deg", "curb_distance_m")
"""Columns of a sample's `kinematics` (and `kinematics_mask`), in this order: the window reader
writes them so and the models read them so (docs/interfaces.md, "Window reader")."""

# Keys of a sample (`WindowDataset[i]`, `batch`, `run`, `run_batch`; docs/interfaces.md,
# "Window reader"): the window reader produces them, augmentation, training and evaluation
# read them. KEY_ because atn_data.layout's STEERING, KINEMATICS and LABELS name MCAP topics.
KEY_FRAMES = "frames"
"""uint8 (w, 160, 320, 3): the window's RGB frames, oldest first."""
KEY_FLOW = "flow"
"""float32 (w, 160, 320, 2): optical flow onto each frame (only with `flow`)."""
KEY_LABELS = "labels"
"""uint8 (w, 160, 320): segmentation class ids per frame (only with `labels`)."""
KEY_LABELS_MASK = "labels_mask"
"""float32 (w,): 1 where a frame has labels (only with `labels`)."""
KEY_KINEMATICS = "kinematics"
"""float32 (w, 4): `KINEMATICS_INPUTS` per frame (0 where absent)."""
KEY_KINEMATICS_MASK = "kinematics_mask"
"""float32 (w, 4): 1 where the source had the kinematics value, else 0."""
KEY_PREV_STEERING = "prev_steering"
"""float32 (w,): human steering of the frame before each frame (0 at a clip start)."""
KEY_STEERING = "steering"
"""float32 (w,): human steering, degrees, in the shards' frame."""
KEY_SPEED_MPS = "speed_mps"
"""float32 (w,): speed of each frame (0 where unknown), for distance-based metrics."""
KEY_LOG_TIME_NS = "log_time_ns"
"""int64 (w,): log time of each frame."""
KEY_WINDOW_FRAMES = "window_frames"
"""int64 (B, window): in a run batch only, each window's places among the batch's frames."""

SAMPLE_KEYS = (
    KEY_FRAMES,
    KEY_KINEMATICS,
    KEY_KINEMATICS_MASK,
    KEY_PREV_STEERING,
    KEY_STEERING,
    KEY_FLOW,
    KEY_LABELS,
    KEY_LABELS_MASK,
    KEY_SPEED_MPS,
    KEY_LOG_TIME_NS,
)
"""Every key a window sample may have, in docs/interfaces.md's order (`KEY_FLOW` and the labels
only when asked for)."""

FRAME_KEYS = (KEY_FRAMES, KEY_FLOW, KEY_LABELS, KEY_LABELS_MASK)
"""The image-sized keys: a run batch holds each frame of these once; the rest are per window."""
