"""`agopp-run --jsonl` into what other programs read: stdout (`-`), a FIFO a reader follows, a
character device; each run a real agopp-run process on the shipped sample."""

import contextlib
import json
import os
import signal
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import pytest

from agopp.runtime.model_files import SAMPLE_DIR

AGOPP_RUN = Path(sys.executable).with_name("agopp-run")
N = 3
# the sample's first N frames in replay order (every frame, by id)
FIRST_IDS = sorted(p.stem for p in (SAMPLE_DIR / "training" / "depth").glob("*.png"))[:N]


def agopp_run(jsonl: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(AGOPP_RUN), "--replay", "sample", "--max-frames", str(N), "--threads", "1",
                           "--quiet", "--jsonl", jsonl], capture_output=True, text=True, timeout=300)


def same_apart_from_timing(records: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in ("elapsed_s", "unix_s", "timings_ms")} for r in records]


@pytest.fixture(scope="module")
def to_stdout():
    return agopp_run("-")


def test_jsonl_dash_writes_the_lines_to_stdout_and_the_summary_to_stderr(to_stdout):
    r = to_stdout
    assert r.returncode == 0, r.stderr[-2000:]
    records = [json.loads(line) for line in r.stdout.splitlines()]  # stdout holds nothing else
    assert [x["frame"] for x in records] == FIRST_IDS
    assert r.stderr.startswith(f"{N} frames, ") and "Traceback" not in r.stderr
    assert not Path("-").exists()


def test_jsonl_into_a_fifo_goes_to_its_reader_and_the_fifo_stays(tmp_path, to_stdout):
    fifo = tmp_path / "lines"
    os.mkfifo(fifo)
    got = []

    def read():
        with open(fifo) as f:
            got.extend(f)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    r = agopp_run(str(fifo))
    if reader.is_alive():  # the run never opened the FIFO: give the reader its end of file
        with contextlib.suppress(OSError):
            os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
    reader.join(10)
    assert r.returncode == 0, r.stderr[-2000:]
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)  # not replaced by a regular file
    assert all(line.endswith("\n") for line in got)
    records = [json.loads(line) for line in got]
    assert [x["frame"] for x in records] == FIRST_IDS
    # the same records the stdout run wrote
    assert same_apart_from_timing(records) == same_apart_from_timing(
        [json.loads(line) for line in to_stdout.stdout.splitlines()])
    assert [p.name for p in tmp_path.iterdir()] == ["lines"]


def test_jsonl_into_character_devices(tmp_path):
    r = agopp_run("/dev/null")
    assert r.returncode == 0, r.stderr[-2000:]
    assert stat.S_ISCHR(os.lstat("/dev/null").st_mode)
    # /dev/full refuses every write: one error line naming it, exit 2, and it stays a device
    r = agopp_run("/dev/full")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert [line for line in r.stderr.splitlines() if line.startswith("error: ")] == \
        ["error: No space left on device writing /dev/full"]
    assert stat.S_ISCHR(os.lstat("/dev/full").st_mode)


def test_a_reader_that_closes_the_pipe_stops_the_run_like_a_signal(tmp_path):
    video = tmp_path / "run.mp4"
    proc = subprocess.Popen([str(AGOPP_RUN), "--replay", "sample", "--loop", "--threads", "1", "--quiet",
                             "--jsonl", "-", "--video", str(video)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        first = [proc.stdout.readline() for _ in range(2)]  # `| head -2`
        proc.stdout.close()
        err = proc.stderr.read()
        proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert [json.loads(line)["frame"] for line in first] == FIRST_IDS[:2]
    assert proc.returncode == 141, err[-2000:]
    assert "Traceback" not in err and "stopped by SIGPIPE: the reader of - closed it" in err.splitlines()
    # the video holds the frames the summary counts, and opens
    n = int(err.split(" frames, ", 1)[0])
    assert n >= 2
    cap = cv2.VideoCapture(str(video))
    n_video = 0
    while cap.read()[0]:
        n_video += 1
    assert n_video == n


@pytest.mark.skipif(not Path("/proc/self/wchan").exists(), reason="needs Linux /proc to see the process wait")
def test_a_stop_while_a_fifo_waits_for_its_reader(tmp_path):
    fifo = tmp_path / "lines"
    os.mkfifo(fifo)
    proc = subprocess.Popen([str(AGOPP_RUN), "--replay", "sample", "--threads", "1", "--quiet", "--jsonl", str(fifo),
                             "--video", str(tmp_path / "run.mp4")], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        wchan = Path(f"/proc/{proc.pid}/wchan")
        deadline = time.monotonic() + 120
        while wchan.read_text() != "wait_for_partner":  # the kernel's wait in open() of a FIFO
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 143 and out == ""
    assert err.splitlines() == ["no frames processed", "stopped by SIGTERM"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lines"]  # no video of no frames
