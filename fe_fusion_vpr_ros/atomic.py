"""Crash-safe writes: a file or directory appears complete under its name, or not at all.

Everything the package saves for a user (checkpoints, place databases, results, plots)
goes through these helpers: data is written to a temporary sibling, flushed to disk with
fsync, then renamed over the target, which POSIX makes atomic within one file system.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

__all__ = ['atomic_directory', 'atomic_write_bytes', 'atomic_write_text', 'fsync_directory']


def fsync_directory(path: Path) -> None:
    """Flush a directory entry so that a rename inside it survives a power loss."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def _temporary_sibling(target: Path, *, directory: bool) -> Iterator[Path]:
    target.parent.mkdir(parents=True, exist_ok=True)
    prefix = f'.{target.name}.tmp-'
    if directory:
        temporary = Path(tempfile.mkdtemp(prefix=prefix, dir=target.parent))
    else:
        fd, name = tempfile.mkstemp(prefix=prefix, dir=target.parent)
        os.close(fd)
        temporary = Path(name)
    try:
        yield temporary
    except BaseException:
        if directory:
            shutil.rmtree(temporary, ignore_errors=True)
        else:
            temporary.unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; returns the path."""
    target = Path(path)
    with _temporary_sibling(target, directory=False) as temporary:
        with open(temporary, 'wb') as stream:
            stream.write(data)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temporary, target)
    fsync_directory(target.parent)
    return target


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically; returns the path."""
    return atomic_write_bytes(path, text.encode('utf-8'))


@contextlib.contextmanager
def atomic_directory(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary directory that replaces ``path`` when the block succeeds.

    The caller writes (and fsyncs) its files into the yielded directory. On success the
    old ``path``, if any, is moved aside, the new one renamed into place, and the old one
    deleted; if the process dies at any point, ``path`` is either the complete old or the
    complete new directory (a leftover ``.NAME.old-*`` or ``.NAME.tmp-*`` sibling may remain
    and is safe to delete). On an exception the temporary directory is removed.
    """
    target = Path(path)
    with _temporary_sibling(target, directory=True) as temporary:
        yield temporary
        for child in temporary.rglob('*'):
            if child.is_dir():
                fsync_directory(child)
        fsync_directory(temporary)
        if target.exists():
            retired = Path(tempfile.mkdtemp(prefix=f'.{target.name}.old-', dir=target.parent))
            os.replace(target, retired / target.name)
            os.replace(temporary, target)
            fsync_directory(target.parent)
            shutil.rmtree(retired, ignore_errors=True)
        else:
            os.replace(temporary, target)
            fsync_directory(target.parent)
