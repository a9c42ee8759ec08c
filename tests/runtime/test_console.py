"""One CLI convention on stderr (runtime/console.py): a progress bar only on a terminal, plain
lines every N items elsewhere, --quiet silences both, and a line before a cold first compile."""

import fcntl
import io
import os
import pty
import struct
import subprocess
import sys
import termios

from agopp.runtime.console import LineProgress, notice_first_compile, progress


class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_line_progress_every_n_and_at_the_end(monkeypatch):
    clock = FakeClock()
    monkeypatch.setattr("agopp.runtime.console.time.monotonic", clock)
    out = io.StringIO()
    seen = []
    for i in LineProgress(range(8), desc="agopp-run", unit="frame", stream=out, every_n=3, every_s=1e9):
        clock.t += 0.5  # 2 frames a second
        seen.append(i)
    assert seen == list(range(8))
    assert out.getvalue().splitlines() == ["agopp-run: 3/8 frame (38 %), 2.0 frame/s",
                                           "agopp-run: 6/8 frame (75 %), 2.0 frame/s",
                                           "agopp-run: 8/8 frame (100 %), 2.0 frame/s"]


def test_line_progress_every_s_without_total_and_postfix(monkeypatch):
    clock = FakeClock()
    monkeypatch.setattr("agopp.runtime.console.time.monotonic", clock)
    out = io.StringIO()
    bar = LineProgress(None, desc="epoch 1/2", unit="batch", stream=out, every_n=10**6, every_s=30.0)
    for _ in range(4):
        clock.t += 20.0
        bar.set_postfix(loss="0.500")
        bar.update(1)
    bar.close()
    bar.close()  # once only
    assert out.getvalue().splitlines() == ["epoch 1/2: 2 batch, 0.1 batch/s, loss=0.500",
                                           "epoch 1/2: 4 batch, 0.1 batch/s, loss=0.500"]


def test_progress_picks_by_the_stream():
    out = io.StringIO()  # not a terminal
    assert list(progress(range(3), desc="x", stream=out)) == [0, 1, 2]
    assert out.getvalue() == "x: 3/3 it (100 %), " + out.getvalue().split(", ", 1)[1]
    quiet = io.StringIO()
    assert list(progress(range(3), desc="x", stream=quiet, disable=True)) == [0, 1, 2] and quiet.getvalue() == ""


def test_compile_notice_only_on_a_cold_cache(capsys):
    assert notice_first_compile(False) is True
    assert capsys.readouterr().err == "compiling kernels, about 20 s, once (numba caches them for later runs)\n"
    assert notice_first_compile(True) is False and notice_first_compile(None) is False
    assert notice_first_compile(False, quiet=True) is False
    assert capsys.readouterr().err == ""


def agopp_run(args, stderr, env_extra):
    env = {**os.environ, **env_extra}
    code = "import sys; from agopp.runtime.cli import entry; sys.argv = ['agopp-run'] + sys.argv[1:]; entry()"
    return subprocess.run([sys.executable, "-c", code, *args], stdout=subprocess.PIPE, stderr=stderr, env=env,
                          timeout=300)


def test_agopp_run_stderr_by_terminal_and_cache(tmp_path):
    args = ["--replay", "sample", "--jsonl", os.devnull]
    # a cold cache and stderr a file: the notice first, then progress as plain lines, no bar redraws
    err_path = tmp_path / "err.txt"
    with open(err_path, "w") as err:
        r = agopp_run(args, err, {"NUMBA_CACHE_DIR": str(tmp_path / "cold_cache")})
    text = err_path.read_text()
    assert r.returncode == 0, text
    lines = text.splitlines()
    assert lines[0] == "compiling kernels, about 20 s, once (numba caches them for later runs)"
    assert lines[1].startswith("agopp-run: 8/8 frame (100 %), ")
    assert "\r" not in text and lines[2].startswith("8 frames, ")
    # the same run, cache now warm, stderr a terminal: no notice, a tqdm bar (carriage-return redraws)
    leader, follower = pty.openpty()
    fcntl.ioctl(follower, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))  # a 100-column terminal
    try:
        r = agopp_run(args, follower, {"NUMBA_CACHE_DIR": str(tmp_path / "cold_cache")})
        os.close(follower)
        chunks = []
        while True:
            try:
                chunk = os.read(leader, 65536)
            except OSError:  # the terminal closed
                break
            if not chunk:
                break
            chunks.append(chunk)
    finally:
        os.close(leader)
    tty_text = b"".join(chunks).decode()
    assert r.returncode == 0
    assert "compiling kernels" not in tty_text and "8/8 [" in tty_text  # tqdm: "8/8 [00:01<00:00, ...]"
    assert "agopp-run: 8/8 frame (100 %)" not in tty_text  # the bar, not the plain line
    # --quiet: no progress at all
    with open(err_path, "w") as err:
        r = agopp_run(args + ["--quiet"], err, {"NUMBA_CACHE_DIR": str(tmp_path / "cold_cache")})
    assert r.returncode == 0 and err_path.read_text().splitlines()[0].startswith("8 frames, ")


def test_is_numba_cached_follows_the_cache_on_disk(tmp_path):
    """A real kernel in a fresh cache folder: not cached before its first call, cached after, and
    still cached in a new process (what the first-run notice asks)."""
    (tmp_path / "kernels_here.py").write_text(
        "from numba import njit\n\n@njit(cache=True)\ndef _twice(x):\n    return 2 * x\n")
    code = ("import sys; sys.path.insert(0, sys.argv[1]); import kernels_here as k; "
            "from agopp.runtime.console import is_numba_cached; before = is_numba_cached(k._twice); "
            "k._twice(3); print(before, is_numba_cached(k._twice))")
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    first = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True, env=env)
    second = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True, env=env)
    assert (first.stdout, second.stdout) == ("False True\n", "True True\n"), first.stderr + second.stderr
    from agopp.runtime.console import is_numba_cached

    assert is_numba_cached(len) is None  # not a numba kernel: cannot tell
