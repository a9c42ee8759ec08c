"""JSON lines: one line per frame, flushed as written.

    {"schema": 1, "frame": ID, "pass": P, "index": I, "t": s | null, "elapsed_s": s, "unix_s": s,
     "detections": [{"class", "score", "box"}, ...], "timings_ms": {...}, "rows": {...} | null,
     "potholes": [...]}

Every field, its unit and frame: the JSON Schema runtime/data/jsonl.schema.json (installed with the
package; JSON_LINES_SCHEMA is its path, the file the tests validate every line against) and
docs/runtime.md. SCHEMA_VERSION goes up when a field changes
meaning or is removed; a new field keeps it.

JsonlSink builds that record from the frame, its detections and the context; JsonLinesFile is the
file it goes into.

Where the lines go (JSONL_RULE, also in `agopp-run --help`): `-` is stdout; an existing path
that is not a regular file (a FIFO, a character device such as /dev/null) is opened as it is
and written to; anything else is a regular file (through a symlink: its target), created or
emptied at the first line (or on close, for a run with no frames) and written line by line as
frames finish, so a reader can follow it (`tail -f`). Lines are written unbuffered (os.write, no Python buffer to flush): each is in
the file or stream when write() returns. In a regular file a line that did not fit (a full
disk, a file-size limit) is cut off again, so the file always ends with a whole line. A stop
signal waits for the frame's line (runtime/stop_signals.py).
"""

from __future__ import annotations

import io
import json
import os
import stat
import sys
import time
from pathlib import Path

import numpy as np

from ..arrays import DepthFrame, Detections
from ..errors import AgoppError
from .context import SinkContext

SCHEMA_VERSION = 1
JSON_LINES_SCHEMA = Path(__file__).resolve().parents[1] / "data" / "jsonl.schema.json"
STDOUT = "-"
JSONL_RULE = ("'-' is stdout (the summary stays on stderr); an existing FIFO or device is written as it is; "
              "a file is written line by line as frames finish (tail -f follows it), each line whole: one "
              "that does not fit on a full disk is cut off again")


def detections_to_json(boxes: np.ndarray, labels: np.ndarray, scores: np.ndarray, class_names) -> list[dict]:
    return [{"class": class_names[int(l)], "score": round(float(s), 4), "box": [round(float(v), 4) for v in b]}
            for b, l, s in zip(boxes, labels, scores)]


class JsonLinesFile:
    """One JSON object per line into stdout, a stream or a regular file (the module docstring)."""

    def __init__(self, path: str | Path):
        self.path = path if path == STDOUT else Path(path)
        self._fd: int | None = None
        self._size = 0  # bytes of whole lines in a regular file
        self._text = None  # a stdout with no file descriptor (a notebook, a test's capture)
        self.kind = "stdout" if path == STDOUT else "file"
        if self.kind == "stdout":
            sys.stdout.flush()  # nothing of Python's buffer may land inside a line
            try:
                self._fd = sys.stdout.fileno()
            except (AttributeError, io.UnsupportedOperation):
                self._text = sys.stdout
            return
        try:
            mode = os.stat(self.path).st_mode  # follows a symlink to what it names
        except FileNotFoundError:
            mode = None
        if mode is not None and stat.S_ISDIR(mode):
            raise AgoppError(f"--jsonl {self.path} is a folder; name a file, a FIFO or '-' (stdout)")
        if mode is not None and not stat.S_ISREG(mode):
            # Opened now, before the first frame: a FIFO waits here for its reader, where a stop
            # signal still ends the run (a signal never cuts a frame's writes).
            self.kind = "stream"
            self._fd = os.open(self.path, os.O_WRONLY)
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)

    def write(self, record: dict) -> None:
        line = json.dumps(record, separators=(",", ":")) + "\n"
        if self._text is not None:
            self._text.write(line)
            self._text.flush()
            return
        data = line.encode()
        if self._fd is None:
            self._open_file()
        done = 0
        try:
            while done < len(data):
                done += os.write(self._fd, data[done:])
        except OSError as e:
            if self.kind == "file":
                os.ftruncate(self._fd, self._size)  # a full disk took part of the line: drop that part
            raise OSError(e.errno, e.strerror, str(self.path)) from None
        self._size += len(data)

    def _open_file(self) -> None:
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o666)

    def close(self) -> None:
        if self.kind == "stdout":
            self._fd = None
            return
        if self._fd is None:
            if self.kind != "file":
                return
            self._open_file()  # a run with no frames: an empty file
        fd, self._fd = self._fd, None
        try:
            if self.kind == "file":
                os.fsync(fd)
        finally:
            os.close(fd)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class JsonlSink:
    """agopp-run --jsonl: the frame's record (module docstring), one line per frame."""

    def __init__(self, path: str | Path):
        self.file = JsonLinesFile(path)

    def write(self, frame: DepthFrame, detections: Detections, context: SinkContext) -> None:
        d = detections
        c = context
        self.file.write({"schema": SCHEMA_VERSION, "frame": frame.frame_id, "pass": c.pass_index, "index": c.index,
                         "t": round(float(frame.stamp_s), 6) if c.has_stamp else None,
                         "elapsed_s": round(c.t_s, 4), "unix_s": round(time.time(), 3),
                         "detections": detections_to_json(d.boxes, d.labels, d.scores, context.class_names),
                         "timings_ms": {k: round(v, 3) for k, v in d.stage_ms.items()},
                         **context.vehicle.to_json()})

    def close(self) -> None:
        self.file.close()
