"""What every agopp-* command shows on stderr, the same way: --version, --quiet, progress, the
first-run compile notice, and the one line a torch-free install answers the torch commands with.

    add_common_options(parser)              --version (from the package metadata) and --quiet
    for x in progress(items, total=n, desc="loading", unit="frame", disable=args.quiet): ...
    notice_first_compile(kernel_is_cached())   "compiling kernels, about 20 s, once" on a cold cache
    raise needs_torch("agopp-train")        error: agopp-train needs PyTorch: pip install 'agopp[train]'
    check_ranges(args, RANGES)              each numeric option in its range, one error naming it

Progress is a tqdm bar only when stderr is a terminal. Anywhere else (a log file, systemd's
journal, a pipe) a bar would be carriage-return redraws, about 30 bytes a redraw (140 KB over
5000 frames), so it is one plain line every PROGRESS_EVERY_N items or PROGRESS_EVERY_S seconds,
whichever comes first, and one at the end.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from importlib import metadata
from pathlib import Path

TRAIN_EXTRA = "agopp[train]"
PROGRESS_EVERY_N = 100
PROGRESS_EVERY_S = 30.0


def package_version() -> str:
    try:
        return metadata.version("agopp")
    except metadata.PackageNotFoundError:  # run from a source tree that was never installed
        return "unknown (not installed)"


def add_version(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--version", action="version", version=f"%(prog)s {package_version()}")


def add_common_options(parser: argparse.ArgumentParser) -> None:
    """--version and --quiet (no progress, no notices; errors and results still print)."""
    add_version(parser)
    parser.add_argument("--quiet", action="store_true", help="no progress bar or progress lines on stderr")


def check_ranges(args: argparse.Namespace, ranges) -> None:
    """Each numeric option within its range, before any work: ranges holds (option, lowest,
    lowest allowed itself?, highest or None); a value outside, or not finite, raises one
    AgoppError naming the option ("--epochs must be >= 1, got 0"). Options left None are skipped."""
    from .errors import AgoppError

    for flag, lo, lo_ok, hi in ranges:
        v = getattr(args, flag[2:].replace("-", "_"))
        if v is None:
            continue
        low = v >= lo if lo_ok else v > lo
        if not (math.isfinite(v) and low and (hi is None or v <= hi)):
            want = f"within [{lo:g}, {hi:g}]" if hi is not None else f"{'>=' if lo_ok else '>'} {lo:g}"
            raise AgoppError(f"{flag} must be {want}, got {v}")


def ranges_help(ranges) -> str:
    """The ranges as one line for an --help epilog."""
    parts = []
    for flag, lo, lo_ok, hi in ranges:
        parts.append(f"{flag} within [{lo:g}, {hi:g}]" if hi is not None else f"{flag} {'>=' if lo_ok else '>'} {lo:g}")
    return "ranges (checked first; outside: one error line naming the option, exit 2): " + "; ".join(parts)


def needs_torch(command: str):
    """The error a torch-free install gives for a command that needs torch (AgoppError)."""
    from .errors import AgoppError

    return AgoppError(f"{command} needs PyTorch: pip install '{TRAIN_EXTRA}'")


def is_torch_missing(error: ModuleNotFoundError) -> bool:
    return (error.name or "").split(".")[0] == "torch"


class LineProgress:
    """tqdm's small interface (iterate, update, set_postfix, close) as plain lines:
    `desc: 300/5000 frame (6 %), 41.2 frame/s` every every_n items or every_s seconds, and at the end."""

    def __init__(self, iterable=None, total=None, desc=None, unit="it", stream=None,
                 every_n: int = PROGRESS_EVERY_N, every_s: float = PROGRESS_EVERY_S):
        self.iterable = iterable
        self.total = total if total is not None else (len(iterable) if hasattr(iterable, "__len__") else None)
        self.desc = desc or "progress"
        self.unit = unit
        self.stream = stream if stream is not None else sys.stderr
        self.every_n, self.every_s = every_n, every_s
        self.n = 0
        self._postfix = ""
        self._t0 = self._t_line = time.monotonic()
        self._n_line = 0
        self._closed = False

    def __iter__(self):
        try:
            for item in self.iterable:
                yield item
                self.update(1)
        finally:
            self.close()

    def update(self, n: int = 1) -> None:
        self.n += n
        now = time.monotonic()
        if self.n - self._n_line >= self.every_n or now - self._t_line >= self.every_s:
            self._line(now)

    def set_postfix(self, **values) -> None:
        self._postfix = ", ".join(f"{k}={v}" for k, v in values.items())

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            if self.n != self._n_line:
                self._line(time.monotonic())

    def _line(self, now: float) -> None:
        self._n_line, self._t_line = self.n, now
        count = f"{self.n}/{self.total}" if self.total else f"{self.n}"
        share = f" ({100 * self.n / self.total:.0f} %)" if self.total else ""
        elapsed = now - self._t0
        rate = f", {self.n / elapsed:.1f} {self.unit}/s" if elapsed > 0 else ""
        post = f", {self._postfix}" if self._postfix else ""
        print(f"{self.desc}: {count} {self.unit}{share}{rate}{post}", file=self.stream, flush=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class _Silent(LineProgress):
    def _line(self, now: float) -> None:
        pass


def progress(iterable=None, total=None, desc=None, unit="it", disable: bool = False, stream=None):
    """A progress bar (tqdm) on a terminal stderr, LineProgress elsewhere, nothing when disabled."""
    stream = stream if stream is not None else sys.stderr
    if disable:
        return _Silent(iterable, total, desc, unit, stream)
    if stream.isatty():
        from tqdm import tqdm

        return tqdm(iterable, total=total, desc=desc, unit=unit, file=stream)
    return LineProgress(iterable, total, desc, unit, stream)


def is_numba_cached(kernel) -> bool | None:
    """Whether numba's on-disk cache already holds a compiled `@njit(cache=True)` kernel (its index
    file <module>.<name>-<line>.pyXY.nbi in the kernel's cache folder), so a caller can say so before
    a cold first run spends its seconds compiling. None when numba gives no cache path (caching or
    the JIT off). The module that owns the kernel asks (pipeline/backproject.py, trainer/synth/render.py)."""
    path = getattr(getattr(kernel, "_cache", None), "cache_path", None)
    py_func = getattr(kernel, "py_func", None)
    if path is None or py_func is None:
        return None
    prefix = f"{py_func.__module__.rsplit('.', 1)[-1]}.{py_func.__qualname__}-"
    return any(p.name.startswith(prefix) for p in Path(path).glob("*.nbi"))


def notice_first_compile(kernels_cached: bool | None, quiet: bool = False) -> bool:
    """One stderr line before the kernels compile on a cold numba cache (a first run is silent
    for about 20 s otherwise); kernels_cached from is_numba_cached (None: cannot tell, no line).
    True when the line was printed."""
    if quiet or kernels_cached is not False:
        return False
    print("compiling kernels, about 20 s, once (numba caches them for later runs)", file=sys.stderr, flush=True)
    return True
