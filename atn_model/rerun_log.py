"""`RUN/train.rrd`: loss and metric curves per step and epoch, and a few validation frames with
the human's and the model's steering (and the predicted segmentation), for the Rerun viewer."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import rerun as rr
from rerun.chunk import RrdReader

import schemas
from atn_data.errors import OutputError
from atn_data.safe_write import check_writable, commit, ensure_folder, temp_path_for

FLUSH_TIMEOUT_S = 30.0  # a file sink stuck on a full disk must not hang training


def _sink_problem(exc: RuntimeError) -> str:
    """Rerun's file-sink error in the words the safe writer uses for the same OS error."""
    text = str(exc)
    if "No space left" in text or "os error 28" in text:
        return "no space left on the device"
    if "Read-only" in text or "os error 30" in text:
        return "read-only file system"
    if "Permission denied" in text or "os error 13" in text:
        return "permission denied"
    return text.splitlines()[0] if text else "the training log cannot be written"


class TrainLog:
    """Writes one Rerun recording while a run trains; a no-op when `path` is None.

    Rerun's file sink writes under a temporary name and only logs its write errors, so at
    close the file is read back: it is renamed into place when complete, else OutputError."""

    def __init__(self, path: Path | None, run_name: str) -> None:
        self.rec: rr.RecordingStream | None = None
        if path is None:
            return
        self.path = Path(path)
        self._tmp = temp_path_for(self.path)
        check_writable(ensure_folder(self.path.parent))
        self.rec = rr.RecordingStream("atn-data-train", recording_id=run_name)
        try:
            self.rec.save(self._tmp)
        except RuntimeError as exc:  # Rerun's file sink reports OS errors as RuntimeError
            self.rec = None
            self._tmp.unlink(missing_ok=True)
            raise OutputError(self.path, f"cannot write: {_sink_problem(exc)}") from exc
        classes = [(c.id, c.name, c.color) for c in schemas.seg_classes()]
        self.rec.log("val", rr.AnnotationContext(classes), static=True)

    def step(self, step: int, losses: dict[str, float]) -> None:
        if self.rec is None:
            return
        self.rec.set_time("step", sequence=step)
        for name, value in losses.items():
            self.rec.log(f"curves/train_step/{name}", rr.Scalars(value))

    def epoch(self, epoch: int, record: dict[str, float | int | None]) -> None:
        if self.rec is None:
            return
        self.rec.set_time("epoch", sequence=epoch)
        for name, value in record.items():
            if isinstance(value, (int, float)) and name != "epoch" and np.isfinite(value):
                self.rec.log(f"curves/epoch/{name}", rr.Scalars(float(value)))

    def frames(
        self,
        epoch: int,
        images: np.ndarray,
        human_deg: np.ndarray,
        model_deg: np.ndarray,
        seg: np.ndarray | None,
    ) -> None:
        """Validation frames: the image once, then per epoch the two angles and segmentation."""
        if self.rec is None:
            return
        self.rec.set_time("epoch", sequence=epoch)
        for k, img in enumerate(images):
            base = f"val/frame_{k}"
            if epoch == 0:
                self.rec.log(f"{base}/image", rr.Image(img), static=True)
            self.rec.log(f"{base}/steering_deg/human", rr.Scalars(float(human_deg[k])))
            self.rec.log(f"{base}/steering_deg/model", rr.Scalars(float(model_deg[k])))
            if seg is not None:
                self.rec.log(f"{base}/segmentation", rr.SegmentationImage(seg[k]))

    def close(self) -> None:
        """Finish the file and put it in place if it reads back whole; a run that failed
        keeps no train.rrd (a resumed run logs the curves again from metrics.json)."""
        if self.rec is None:
            return
        rec, self.rec = self.rec, None
        try:
            rec.flush(timeout_sec=FLUSH_TIMEOUT_S)
        finally:
            rec.disconnect()
        if sys.exc_info()[1] is not None or not _complete(self._tmp):
            self._tmp.unlink(missing_ok=True)
            if sys.exc_info()[1] is None:
                raise OutputError(self.path, "cannot write: the Rerun log did not reach the disk")
            return
        commit(self._tmp, self.path)


def _complete(path: Path) -> bool:
    """The .rrd reads back to its end (the file sink hit no write error)."""
    try:
        for _ in RrdReader(path).stream():
            pass
    except (RuntimeError, OSError, ValueError):
        return False
    return True
