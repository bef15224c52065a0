"""Atomic, durable writes: whoever reads a path (a rerun after a crash, or after a power loss) finds the old
contents or the new ones, never part of them.

A file is written under a temporary name beside its path, flushed to disk, and renamed over it; a directory is
written whole under a temporary name, flushed file by file (``fsync_tree``), and renamed by its writer. Without
the flushes a rename can reach the disk before the data it names, and a power loss then leaves an empty file
under the final name.
"""

from __future__ import annotations

import json
import os
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import numpy as np


def fsync_path(path: str | os.PathLike) -> None:
    """Flush a file's data, or a directory's entries, to disk. A file that cannot be flushed is an error; a
    directory that cannot be (Windows, some network and FUSE filesystems) keeps its entries as durable as its
    filesystem makes them, since by then the rename it would flush has been done."""
    if os.path.isdir(path):
        try:
            fd = os.open(path, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
        except OSError:
            return
        try:
            os.fsync(fd)
        except OSError:
            pass
        finally:
            os.close(fd)
        return
    fd = os.open(path, os.O_RDWR if os.name == "nt" else os.O_RDONLY)  # Windows flushes only writable handles
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_tree(root: str | os.PathLike) -> None:
    """Flush every file and directory under ``root`` (before it is renamed into place)."""
    for directory, _, files in os.walk(root):
        for name in files:
            fsync_path(os.path.join(directory, name))
        fsync_path(directory)


@contextmanager
def atomic_file(path: str | os.PathLike, suffix: str | None = None, durable: bool = True) -> Iterator[Path]:
    """Yield a hidden temporary name beside ``path`` to write to; when the block ends without an error, the file
    is flushed (``durable``) and renamed over ``path``. On an error it is removed and ``path`` is left as it was.

    The temporary name ends in ``suffix`` (default: ``path``'s), since writers such as ffmpeg, OpenCV and
    matplotlib pick the format by it; whoever lists a directory by suffix must skip hidden names. A cache that is
    checked when read and rebuilt when bad can skip the flush (``durable=False``).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    suffix = path.suffix if suffix is None else suffix
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}-{threading.get_ident()}{suffix}")
    try:
        yield tmp
        if durable:
            fsync_path(tmp)
        os.replace(tmp, path)
        if durable:
            fsync_path(path.parent)
    finally:
        tmp.unlink(missing_ok=True)


def file_sha256(path: str | os.PathLike) -> str:
    import hashlib

    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def unwritable_reason(path: str | os.PathLike) -> str | None:
    """Why a file cannot be written at ``path``, or None: checked before long work, so that it is not lost."""
    path = Path(path)
    if path.is_dir():
        return "is a directory; give a file name"
    folder = path.parent
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent  # atomic_file creates the missing ones
    if not folder.is_dir():
        return f"{folder} is a file, not a folder"
    if not os.access(folder, os.W_OK | os.X_OK):
        return f"no permission to write in {folder}"
    return None


def write_json_atomic(path: str | os.PathLike, obj) -> None:
    with atomic_file(path) as tmp:
        tmp.write_text(json.dumps(obj, indent=1, default=jsonable))


def jsonable(o):
    """numpy scalars and arrays, as JSON (simulator results are full of them)."""
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")
