"""Rows of one camera frame each (the frame, its steering, kinematics and controls) written a
block at a time: the bytes `RecordingWriter.image`, `steering`, `kinematics` and `controls`
write one call each. A block's payloads are formatted a column at a time and handed to
`RecordingWriter.write_batch` as columns (a tub's thousands of frames then pay no Python step
per message in the writer); where the writer cannot take a batch, `write_many` writes it."""

from __future__ import annotations

import numpy as np

from atn_data.layout import (
    CONTROLS,
    CONTROLS_TEMPLATE,
    KINEMATICS,
    KINEMATICS_FIELDS,
    KINEMATICS_TEMPLATE,
    STEERING,
    RecordingWriter,
    controls_payloads,
    kinematics_payloads,
    number_bytes,
    steering_payloads,
    steering_template,
)
from atn_data.protobuf import image_heads, image_parts, image_tail

BLOCK_ROWS = 256  # a few MB of frames held at most
_NULLS = len(KINEMATICS_FIELDS) - 1  # the kinematics fields a row leaves null: all but speed


class FrameRows:
    """Rows added in time order, written when `BLOCK_ROWS` are held and at `flush`, which the
    caller calls before anything else writes to the recording (its order is the calls')."""

    def __init__(self, writer: RecordingWriter, topic: str, steering_frame: str) -> None:
        self._writer, self._topic, self._frame = writer, topic, steering_frame
        self._frame_id = topic.rsplit("/", 1)[-1]
        self._steering = steering_template(steering_frame)  # an unknown frame is refused here
        bare = b"%b" + KINEMATICS_TEMPLATE[0] + b"%b" + CONTROLS_TEMPLATE[0]
        self._templates = (bare, b"%b" + self._steering[0] + bare)  # a row's JSON records
        self._rows: list[tuple] = []

    def add(
        self,
        t_ns: int,
        data: bytes,
        fmt: str,
        steering_deg: float | None,
        speed_mps: float | None = None,
        throttle: float | None = None,
        brake: float | None = None,
    ) -> None:
        """One row: its frame (`data`, bytes untouched), its steering (None: no steering
        message), its kinematics' speed (the other fields null) and its controls."""
        self._rows.append((t_ns, data, fmt, steering_deg, speed_mps, throttle, brake))
        if len(self._rows) >= BLOCK_ROWS:
            self.flush()

    def flush(self) -> None:
        """Write the rows held, in order."""
        if not self._rows:
            return
        rows, self._rows = self._rows, []
        if not self._write_batch(rows):
            self._write_many(rows)

    def _write_batch(self, rows: list[tuple]) -> bool:
        """The rows as columns (`RecordingWriter.write_batch`); False, nothing written, where
        the writer cannot take them."""
        times, data, fmts, steering, speed, throttle, brake = zip(*rows, strict=True)
        n = len(rows)
        t = np.asarray(times, dtype=np.int64)
        steered = np.fromiter((deg is not None for deg in steering), dtype=bool, count=n)
        sizes = np.fromiter(map(len, data), dtype=np.int64, count=n)
        heads = image_heads(t, sizes)
        tails = {fmt: image_tail(fmt, self._frame_id) for fmt in set(fmts)}
        tail = [tails[fmt] for fmt in fmts]
        angle = number_bytes([0.0 if deg is None else deg for deg in steering], n)
        speed_text, throttle_text, brake_text = (
            number_bytes(c, n) for c in (speed, throttle, brake)
        )
        # each row's messages: its frame, its steering where it has one, kinematics, controls
        per_row = 3 + steered.astype(np.int64)
        first = np.cumsum(per_row) - per_row
        topic_of = np.empty(int(per_row.sum()), dtype=np.intp)
        lengths = np.empty(len(topic_of), dtype=np.int64)
        at = first + steered  # the message before kinematics
        topic_of[first], topic_of[first[steered] + 1] = 0, 1
        topic_of[at + 1], topic_of[at + 2] = 2, 3
        head_sizes = np.fromiter(map(len, heads), dtype=np.int64, count=n)
        tail_sizes = np.fromiter(map(len, tail), dtype=np.int64, count=n)
        lengths[first] = head_sizes + sizes + tail_sizes
        lengths[first[steered] + 1] = self._steering[1] + angle[1][steered]
        lengths[at + 1] = KINEMATICS_TEMPLATE[1] + speed_text[1] + 4 * _NULLS
        lengths[at + 2] = CONTROLS_TEMPLATE[1] + throttle_text[1] + brake_text[1]
        nulls = (b"null",) * _NULLS

        def assemble(headers: np.ndarray) -> list[bytes | memoryview]:
            records = headers.view(f"V{headers.dtype.itemsize}").tolist()
            logged: list[bytes] = [b""] * n
            for steer in (False, True):
                which = np.flatnonzero(steered == steer).tolist()
                template = self._templates[steer]
                for i in which:
                    k = first[i]
                    fields = (records[k + 1], angle[0][i]) if steer else ()
                    kin, ctl = records[k + 1 + steer], records[k + 2 + steer]
                    logged[i] = template % (
                        *fields,
                        kin,
                        speed_text[0][i],
                        *nulls,
                        ctl,
                        throttle_text[0][i],
                        brake_text[0][i],
                    )
            parts: list[bytes | memoryview] = []
            image_records = [records[k] for k in first.tolist()]
            for i in range(n):
                parts += (image_records[i], heads[i], data[i], tail[i], logged[i])
            return parts

        return self._writer.write_batch(
            (self._topic, STEERING, KINEMATICS, CONTROLS),
            topic_of,
            np.repeat(t, per_row),
            lengths,
            assemble,
        )

    def _write_many(self, rows: list[tuple]) -> None:
        """The rows one message at a time (`RecordingWriter.write_many`), where write_batch
        cannot take them: the first block, which registers the channels, or an mcap the batched
        path was not checked against."""
        times, data, fmts, steering, speed, throttle, brake = zip(*rows, strict=True)
        n = len(rows)
        steered = [i for i, deg in enumerate(steering) if deg is not None]
        texts = steering_payloads([steering[i] for i in steered], self._frame)
        steer_payloads = dict(zip(steered, texts, strict=True))
        kinematics = kinematics_payloads(n, speed_mps=speed)
        controls = controls_payloads(n, throttle=throttle, brake=brake)
        messages: list[tuple] = []
        add = messages.append
        topic, frame_id = self._topic, self._frame_id
        for i, t in enumerate(times):
            add((topic, t, image_parts(t, data[i], fmts[i], frame_id)))
            if i in steer_payloads:
                add((STEERING, t, steer_payloads[i]))
            add((KINEMATICS, t, kinematics[i]))
            add((CONTROLS, t, controls[i]))
        self._writer.write_many(messages)
