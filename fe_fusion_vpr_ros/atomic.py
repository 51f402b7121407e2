"""Crash-safe writes: a file or directory appears complete under its name, or not at all.

Everything the package saves for a user (checkpoints, place databases, results, plots)
goes through these helpers: data is written to a temporary sibling, flushed to disk with
fsync, then renamed over the target, which POSIX makes atomic within one file system.

A directory cannot be renamed over a non-empty one, so :func:`atomic_path` (a file or a
directory tree, such as a bag) and :func:`atomic_directory` move the old copy aside first,
leaving a short window in which the name is absent. Data that is
read while it is rewritten (a place database the node reloads) uses
:func:`versioned_directory` instead: version folders plus a ``CURRENT`` pointer file that
is replaced atomically, the scheme of LevelDB's ``CURRENT`` and ``MANIFEST`` files.

Everything created here follows the user's umask, like a plain ``open``: temporaries are
made with mode 0o666 / 0o777 for the kernel to mask, not with :mod:`tempfile`, whose
0o600 / 0o700 would be renamed into place and make a map unreadable to the user's group.
"""

from __future__ import annotations

import contextlib
import fcntl
import logging
import os
import re
import secrets
import shutil
import socket
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from fe_fusion_vpr_ros.errors import AtomicWriteError

__all__ = [
    'CURRENT_POINTER',
    'VersionBuild',
    'atomic_directory',
    'atomic_path',
    'atomic_write_bytes',
    'atomic_write_text',
    'current_version',
    'fsync_directory',
    'versioned_directory',
]


def fsync_directory(path: Path) -> None:
    """Flush a directory entry so that a rename inside it survives a power loss.

    Works on a regular file too (flushes its data), which :func:`versioned_directory` uses.
    """
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _create_unique(parent: Path, prefix: str, *, directory: bool) -> Path:
    """Create a new empty file or folder ``parent/prefix<random hex>``; the umask sets its mode.

    What :func:`tempfile.mkstemp` / :func:`tempfile.mkdtemp` do, with mode 0o666 / 0o777
    instead of 0o600 / 0o700, so that what is renamed into place later is as readable as
    any file the user creates (``O_EXCL`` and ``mkdir`` still never reuse a name).
    """
    for _ in range(100):
        candidate = parent / f'{prefix}{secrets.token_hex(8)}'
        try:
            if directory:
                candidate.mkdir(0o777)
            else:
                os.close(os.open(candidate, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o666))
        except FileExistsError:
            continue
        return candidate
    msg = f'{parent}: no unused name starting with {prefix!r} in 100 tries'
    raise FileExistsError(msg)


@contextlib.contextmanager
def _temporary_sibling(target: Path, *, directory: bool) -> Iterator[Path]:
    target.parent.mkdir(parents=True, exist_ok=True)
    temporary = _create_unique(target.parent, f'.{target.name}.tmp-', directory=directory)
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
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a not-yet-existing staging path that replaces ``path`` when the block succeeds.

    The caller creates a file or a directory tree at the yielded path (a bag writer
    decides which). On success every file and folder is fsynced, the old ``path``, if
    any, is moved aside, the new one renamed into place, and the old one deleted; if the
    process dies at any point, ``path`` is either the complete old or the complete new
    one (a leftover ``.NAME.tmp-*`` sibling may remain and is safe to delete); but between
    the two renames the name is briefly absent, and a reader at that instant (or after a
    crash at that instant) finds nothing. Use :func:`versioned_directory` where that
    matters. On an exception the staging area is removed.
    """
    target = Path(path)
    with _temporary_sibling(target, directory=True) as staging:
        staged = staging / target.name
        yield staged
        for child in [staged, *staged.rglob('*')] if staged.is_dir() else [staged]:
            fsync_directory(child)
        fsync_directory(staged.parent)
        if target.exists():
            os.replace(target, staging / '.replaced')
        os.replace(staged, target)
        fsync_directory(target.parent)
        shutil.rmtree(staging, ignore_errors=True)


@contextlib.contextmanager
def atomic_directory(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield an empty directory that replaces ``path`` when the block succeeds (:func:`atomic_path`)."""
    with atomic_path(path) as staged:
        staged.mkdir()
        yield staged


#: Name of the pointer file inside a versioned directory.
CURRENT_POINTER = 'CURRENT'
_VERSION_NAME = re.compile(r'v(\d{6,})-([0-9a-f]{8})')
_BUILD_PREFIX = '.build-'


def _version_number(name: str) -> int | None:
    match = _VERSION_NAME.fullmatch(name)
    return int(match.group(1)) if match else None


def current_version(path: str | os.PathLike[str]) -> Path | None:
    """Return the published version folder of a versioned directory, or None if none yet.

    Raises :class:`AtomicWriteError` if ``path`` holds a pointer that names no valid version.
    """
    root = Path(path)
    pointer = root / CURRENT_POINTER
    try:
        name = pointer.read_text(encoding='utf-8').strip()
    except FileNotFoundError:
        return None
    except (OSError, UnicodeDecodeError) as err:
        msg = f'{pointer}: cannot read the version pointer: {err}'
        raise AtomicWriteError(msg) from err
    if _version_number(name) is None:
        msg = f'{pointer}: expected a version name like v000001-0123abcd, found {name[:80]!r}'
        raise AtomicWriteError(msg)
    version = root / name
    if not version.is_dir():
        msg = f'{pointer}: names version {name!r}, but {version} is not a directory'
        raise AtomicWriteError(msg)
    return version


_LOCK_NAME = '.lock'
_LOG = logging.getLogger(__name__)


def _writer_identity() -> str:
    program = Path(sys.argv[0]).name if sys.argv and sys.argv[0] else 'python'
    since = time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())
    return f'pid {os.getpid()} on {socket.gethostname()} ({program}), writing since {since}\n'


def _lock_as_writer(root: Path, lock_fd: int) -> None:
    """Take the exclusive writer lock and name this process in the lock file while it holds it.

    A writer that has to wait logs who holds the lock first: a save that seems to hang
    is then explained (another process's save of a large map, or a stuck one to look at).
    """
    try:
        fcntl.flock(lock_fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = os.pread(lock_fd, 512, 0).decode(errors='replace').strip() or 'a writer that has not named itself yet'
        _LOG.warning('%s: waiting for the writer holding %s: %s', root, root / _LOCK_NAME, holder)
        fcntl.flock(lock_fd, fcntl.LOCK_EX)
    os.ftruncate(lock_fd, 0)
    os.pwrite(lock_fd, _writer_identity().encode(), 0)


def _unlock_as_writer(lock_fd: int) -> None:
    with contextlib.suppress(OSError):  # the name is a courtesy; the lock goes with the descriptor
        os.ftruncate(lock_fd, 0)
    os.close(lock_fd)
_POINTER_TEMPORARY_PREFIX = f'.{CURRENT_POINTER}.tmp-'


def _is_own_artifact(child: Path) -> bool:
    """Whether ``child`` is something :func:`versioned_directory` makes (kept or abandoned)."""
    return (child.name == _LOCK_NAME or child.name.startswith((_BUILD_PREFIX, _POINTER_TEMPORARY_PREFIX))
            or _version_number(child.name) is not None)


def _remove_unreferenced(root: Path, keep: str | None) -> None:
    """Delete versions other than ``keep``, builds and pointer temporaries; nothing else in ``root``.

    Only called with the writer lock held: every build then belongs to a writer that died
    (a build exists only while its writer holds the lock), every version but ``keep`` is
    retired or was never published.
    """
    for child in root.iterdir():
        if child.is_symlink() or child.name == keep:
            continue
        if child.is_dir() and (_version_number(child.name) is not None
                               or child.name.startswith(_BUILD_PREFIX)):
            shutil.rmtree(child, ignore_errors=True)
        elif child.is_file() and child.name.startswith(_POINTER_TEMPORARY_PREFIX):
            child.unlink(missing_ok=True)


@dataclass(frozen=True)
class VersionBuild:
    """The folder a :func:`versioned_directory` block writes, and the versions around it.

    ``previous`` is the version that was current when the block started (read with the
    writer lock held, so no other writer can publish until the block ends; None for a
    new directory): a caller doing optimistic concurrency compares it with the version
    its data came from and raises in the block to publish nothing. ``version`` is the
    name the build is published under when the block succeeds.
    """

    path: Path
    version: str
    previous: str | None


@contextlib.contextmanager
def versioned_directory(path: str | os.PathLike[str]) -> Iterator[VersionBuild]:
    """Yield an empty folder that becomes the current version of ``path`` when the block succeeds.

    ``path`` is a stable directory holding version folders (``v000007-1a2b3c4d``) and a
    pointer file, ``CURRENT``, naming the complete one. The caller writes its files into
    the yielded :attr:`VersionBuild.path`; then every file and folder is fsynced, the build
    folder renamed to :attr:`VersionBuild.version`, and ``CURRENT`` replaced atomically
    (:func:`atomic_write_text`). Unlike :func:`atomic_directory` there is no moment in
    which ``path`` is absent or incomplete: a reader resolving :func:`current_version` at
    any instant, or after the writer was killed at any point, finds the complete old or
    the complete new version. An exception in the block publishes nothing.

    An exclusive ``flock`` on ``path/.lock``, held from before the block until the
    pointer is replaced, serializes writers of all processes (and threads); while it holds
    the lock a writer names itself in that file (pid, host, program, start time), and a
    writer that must wait logs that name at WARNING level before it waits. A killed
    writer's lock goes with its process, but its ``.build-*`` folder stays: every save
    therefore deletes, before it builds, the builds and unpublished versions that are
    there (with the lock held, no live writer has one), so a series of killed saves never
    fills the disk; versions no longer named by ``CURRENT`` are deleted after publishing.

    Refuses (:class:`AtomicWriteError`) to write into an existing non-empty directory that
    is not a versioned directory, so it never mixes its files into unrelated data; the
    ``.lock`` it made there to find that out is removed again.
    """
    root = Path(path)
    if root.exists() and not root.is_dir():
        msg = f'{root}: expected a directory for a versioned save, found a file'
        raise AtomicWriteError(msg)
    root.mkdir(parents=True, exist_ok=True)
    lock_existed = (root / _LOCK_NAME).exists()
    # Opened for writing: NFS emulates flock with fcntl locks, and an exclusive one needs it.
    lock_fd = os.open(root / _LOCK_NAME, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
    try:
        _lock_as_writer(root, lock_fd)
    except BaseException:
        os.close(lock_fd)  # never took the lock: the name in the file is another writer's
        raise
    try:
        previous = current_version(root)
        if previous is None and not all(_is_own_artifact(child) for child in root.iterdir()):
            if not lock_existed:  # the refused save leaves the unrelated directory as it found it
                (root / _LOCK_NAME).unlink(missing_ok=True)
            msg = (f'{root}: not empty and has no {CURRENT_POINTER} pointer; refusing to save '
                   'a versioned directory over unrelated files')
            raise AtomicWriteError(msg)
        number = 1 + max((_version_number(c.name) or 0 for c in root.iterdir()), default=0)
        _remove_unreferenced(root, keep=previous.name if previous else None)
        build = VersionBuild(path=_create_unique(root, _BUILD_PREFIX, directory=True),
                             version=f'v{number:06d}-{secrets.token_hex(4)}',
                             previous=previous.name if previous else None)
        try:
            yield build
            for child in build.path.rglob('*'):
                if child.is_file() or child.is_dir():
                    fsync_directory(child)
            fsync_directory(build.path)
            os.replace(build.path, root / build.version)
            fsync_directory(root)
        except BaseException:
            shutil.rmtree(build.path, ignore_errors=True)
            raise
        atomic_write_text(root / CURRENT_POINTER, build.version + '\n')
        _remove_unreferenced(root, keep=build.version)
    finally:
        _unlock_as_writer(lock_fd)
