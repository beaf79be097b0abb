"""Load-time augmentations of a window sample (the dict WindowDataset yields), as the paper
lists them: horizontal flip, brightness in HSV's V channel, crop of sky and hood. Each applies to
the whole window alike (one flip, one brightness factor) so consecutive frames stay consistent.
Plug `TrainAugment()` into `WindowDataset(augment=...)`.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from atn_data.windows import KINEMATICS_INPUTS, Sample

# Flip mirrors left and right: heading and lateral offset change sign, speed and accel do not.
FLIP_NEGATED = tuple(KINEMATICS_INPUTS.index(k) for k in ("heading_deg", "curb_distance_m"))
CROP_TOP, CROP_BOTTOM = 60, 25  # rows of sky and of hood in a 160-row simulator frame


def hflip(sample: Sample) -> Sample:
    """Mirror the frames (and labels and flow); negate steering, heading and curb offset."""
    out = dict(sample)
    out["frames"] = np.ascontiguousarray(sample["frames"][:, :, ::-1])
    out["steering"] = -sample["steering"] + 0.0  # + 0.0: no negative zeros
    out["prev_steering"] = -sample["prev_steering"] + 0.0
    kin = sample["kinematics"].copy()
    kin[:, FLIP_NEGATED] = -kin[:, FLIP_NEGATED] + 0.0
    out["kinematics"] = kin
    if "labels" in sample:
        out["labels"] = np.ascontiguousarray(sample["labels"][:, :, ::-1])
    if "flow" in sample:
        flow = np.ascontiguousarray(sample["flow"][:, :, ::-1])
        flow[..., 0] = -flow[..., 0] + 0.0
        out["flow"] = flow
    return out


def brightness(sample: Sample, factor: float) -> Sample:
    """Scale HSV's V channel of every frame by `factor` (clipped); float HSV, so hue and
    saturation survive the round trip (8-bit HSV quantises hue to 2 degrees)."""
    frames = sample["frames"]
    # All frames stacked as the rows of one image: the conversions are per pixel and the rows
    # keep their width, so this is each frame converted on its own, in two calls.
    rows = frames.reshape(-1, *frames.shape[-2:])
    hsv = cv2.cvtColor(rows.astype(np.float32) * (1.0 / 255.0), cv2.COLOR_RGB2HSV)
    hsv[..., 2] = np.minimum(hsv[..., 2] * factor, 1.0)
    back = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
    out = np.clip(np.rint(back * 255.0), 0, 255).astype(np.uint8)
    return {**sample, "frames": out.reshape(frames.shape)}


def crop(
    sample: Sample,
    top: int = CROP_TOP,
    bottom: int = CROP_BOTTOM,
    size: tuple[int, int] | None = None,
) -> Sample:
    """Remove `top` rows (sky) and `bottom` rows (hood) from frames, labels and flow; resize
    to `size` = (height, width) when given (PilotNet takes 66 x 200)."""
    out = dict(sample)
    for key in ("frames", "labels", "flow"):
        if key not in sample:
            continue
        arr = sample[key]
        cut = arr[:, top : arr.shape[1] - bottom]
        if size is not None:
            cut = _resize(cut, size, key)
        out[key] = np.ascontiguousarray(cut)
    return out


def _resize(arr: np.ndarray, size: tuple[int, int], key: str) -> np.ndarray:
    h, w = size
    interp = cv2.INTER_NEAREST if key == "labels" else cv2.INTER_AREA
    out = np.stack([cv2.resize(a, (w, h), interpolation=interp) for a in arr])
    if key == "flow":  # flow is in pixels: rescale with the image
        out = out * np.asarray([w / arr.shape[2], h / arr.shape[1]], np.float32)
    return out.astype(arr.dtype, copy=False)


@dataclass
class TrainAugment:
    """Random flip (probability `flip_p`) and brightness factor drawn uniformly from
    `brightness_range`, then an optional fixed crop. The paper draws the V factor "from 0 to
    10"; the default range here is the narrower one NVIDIA-style pipelines use."""

    flip_p: float = 0.5
    brightness_range: tuple[float, float] | None = (0.25, 1.25)
    crop_rows: tuple[int, int] | None = None  # (top, bottom)
    crop_size: tuple[int, int] | None = None  # (height, width) after cropping

    def __call__(self, sample: Sample, rng: np.random.Generator) -> Sample:
        if rng.random() < self.flip_p:
            sample = hflip(sample)
        if self.brightness_range is not None:
            lo, hi = self.brightness_range
            sample = brightness(sample, float(rng.uniform(lo, hi)))
        if self.crop_rows is not None:
            sample = crop(sample, *self.crop_rows, size=self.crop_size)
        return sample
