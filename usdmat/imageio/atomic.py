"""Atomic writes: a temporary file or folder next to the target, renamed over it only once complete.

Every writer in usdmat goes through these, so a failed or interrupted run leaves either the old output or none,
never a half-written texture or asset folder. Temporaries are named `.<target>.<pid>.<random>.tmp` (and `.old` for a
folder being replaced): a process killed with SIGKILL cannot clean up, so the next write of the same target removes
the temporaries whose process is gone (:func:`sweep_stale`).
"""

from __future__ import annotations

import errno
import os
import re
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from usdmat.errors import ExportError

__all__ = ["atomic_dir", "atomic_file", "sweep_stale", "write_failure"]

# what follows `.<target>.` in a temporary's name: pid, tempfile's 8 random characters, kind (+ a file's suffix)
_STALE = re.compile(r"(\d+)\.[a-z0-9_]{8}\.(?:tmp|old)(?:\.[^.]*)?")


# errno -> what a user should know; a full disk shows up as any of them
_FULL_DISK = {errno.ENOSPC: "the disk is full", errno.EDQUOT: "the disk quota is used up",
              errno.EFBIG: "the file is larger than this system allows (a file size limit, ulimit -f)"}


def write_failure(path, exc: BaseException, what: str = "cannot write") -> ExportError:
    """An ExportError for an OSError (or a library's text naming one) met while writing `path`: one line."""
    reason = _FULL_DISK.get(getattr(exc, "errno", None))
    if reason is None:
        text = str(exc)
        for code, meaning in _FULL_DISK.items():
            if os.strerror(code) in text:
                reason = meaning
                break
    if reason is None:
        reason = getattr(exc, "strerror", None) or " ".join(str(exc).split())[:300] or type(exc).__name__
    return ExportError(f"{path}: {what}: {reason}")


def _umask() -> int:
    # Read without changing it (os.umask can only be read by setting it, which races with other threads).
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    return 0o022


def _check_parent(path: Path) -> Path:
    parent = path.parent
    if not parent.is_dir():
        raise ExportError(f"{path}: the output folder {parent} does not exist or is not a folder; create it first")
    sweep_stale(path)
    return parent


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def sweep_stale(path) -> list[Path]:
    """Delete the temporaries of earlier writes of ``path`` whose process no longer runs (killed, crashed).

    Only names of the exact form this module makes are touched, and never those of a running process, so a
    concurrent writer of another target (even one whose name starts like this one) keeps its temporaries.

    Returns
    -------
    list of Path
        What was removed.
    """
    path = Path(path)
    prefix = f".{path.name}."
    removed = []
    try:
        candidates = [p for p in path.parent.iterdir() if p.name.startswith(prefix)]
    except OSError:
        return removed
    for tmp in candidates:
        match = _STALE.fullmatch(tmp.name[len(prefix):])
        if not match or int(match.group(1)) == os.getpid() or _alive(int(match.group(1))):
            continue
        if tmp.is_dir() and not tmp.is_symlink():
            shutil.rmtree(tmp, ignore_errors=True)
        else:
            tmp.unlink(missing_ok=True)
        removed.append(tmp)
    return removed


def _prefix(path: Path) -> str:
    return f".{path.name}.{os.getpid()}."


@contextmanager
def atomic_file(path) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; rename it over ``path`` when the block succeeds.

    The temporary name keeps the extension (OpenImageIO picks the format from it). On any exception the
    temporary file is removed and the target is left as it was. The file gets the permissions a plain
    ``open()`` would give (0666 minus the umask), not mkstemp's 0600.

    Raises
    ------
    ExportError
        The folder is missing or not writable, the writer raised an OSError (a full disk), or the rename fails.
    """
    path = Path(path)
    parent = _check_parent(path)
    try:
        fd, tmp_name = tempfile.mkstemp(dir=parent, prefix=_prefix(path), suffix=f".tmp{path.suffix}")
    except OSError as exc:
        raise ExportError(f"{path}: cannot write in {parent}: {exc.strerror}") from exc
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        if not tmp.is_file():
            raise ExportError(f"{path}: the writer produced no file")
        os.chmod(tmp, 0o666 & ~_umask())
        with open(tmp, "rb") as fh:  # flush to disk before the rename makes it visible
            os.fsync(fh.fileno())
        try:
            os.replace(tmp, path)
        except OSError as exc:
            raise ExportError(f"{path}: cannot replace the target: {exc.strerror}") from exc
    except OSError as exc:  # the writer's own I/O error (a full disk): one message naming the file
        tmp.unlink(missing_ok=True)
        raise write_failure(path, exc) from exc
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


@contextmanager
def atomic_dir(path, *, overwrite: bool = True) -> Iterator[Path]:
    """Yield a temporary folder next to ``path``; move it to ``path`` when the block succeeds.

    An existing folder at ``path`` is replaced when ``overwrite`` is true: it is renamed aside, the new folder
    renamed in, and the old one deleted, so a reader sees either the old or the new folder complete (for an
    instant between the two renames, neither). On any exception the temporary folder is deleted and ``path``
    is untouched.

    Raises
    ------
    ExportError
        Missing parent, a file or a symbolic link at ``path``, ``path`` exists and ``overwrite`` is false, or a
        rename fails.
    """
    path = Path(path)
    if path.is_symlink():
        # renames would only replace the link, but whatever resolved the path first would write where it points
        raise ExportError(f"{path}: is a symbolic link (to {os.readlink(path)}); usdmat does not replace or write "
                          "through links: remove it or choose another name")
    parent = _check_parent(path)
    if path.exists() and (not path.is_dir() or not overwrite):
        what = "a file" if not path.is_dir() else "a folder (pass overwrite=True to replace it)"
        raise ExportError(f"{path}: already exists and is {what}")
    try:
        tmp = Path(tempfile.mkdtemp(dir=parent, prefix=_prefix(path), suffix=".tmp"))
    except OSError as exc:
        raise ExportError(f"{path}: cannot write in {parent}: {exc.strerror}") from exc
    try:
        try:
            yield tmp
        except OSError as exc:  # the writer's own I/O error (a full disk): one message naming the target
            raise write_failure(path, exc) from exc
        os.chmod(tmp, 0o777 & ~_umask())
        if path.exists():
            backup = Path(tempfile.mkdtemp(dir=parent, prefix=_prefix(path), suffix=".old"))
            os.rmdir(backup)
            os.rename(path, backup)
            try:
                os.rename(tmp, path)
            except OSError:
                os.rename(backup, path)
                raise
            shutil.rmtree(backup, ignore_errors=True)
        else:
            os.rename(tmp, path)
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise ExportError(f"{path}: cannot move the finished folder into place: {exc}") from exc
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise

