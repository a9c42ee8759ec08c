"""What the dataset tools share: a folder's frame ids and the progress bar."""

from __future__ import annotations

from pathlib import Path

from ..console import progress as progress_bar


def frame_ids(folder: Path, suffix: str) -> list[str]:
    """Six-digit frame ids of folder/NNNNNN<suffix>, sorted."""
    return sorted(p.stem for p in folder.glob(f"*{suffix}") if len(p.stem) == 6 and p.stem.isdigit())


def progress(items, desc: str, quiet: bool = False):
    """A bar on a terminal, a line every so often elsewhere (runtime/console.py), nothing if quiet."""
    return progress_bar(items, desc=desc, unit="frame", disable=quiet)
