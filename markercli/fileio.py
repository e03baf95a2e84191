"""Atomic file output: write to a temporary file beside the target, fsync it, rename it, fsync the folder.

A crash or an error half-way never leaves a half-written output file behind, and a power
cut after the rename never leaves an empty one (the bytes are on the disk before the name).
"""

from __future__ import annotations

import contextlib
import errno
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

from markercli.errors import InputError


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path with the same suffix as `path`, in the same folder.

    Write the file there (cv2.imwrite, savefig, ...); on a clean exit it is
    renamed onto `path`, on an exception it is deleted.
    """
    target = Path(path)
    folder = target.parent if str(target.parent) else Path(".")
    made = _missing_folders(folder)  # removed again if nothing gets written into them
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        _remove_if_empty(made)
        raise InputError(f"cannot create folder {folder}: {exc.strerror}") from exc
    try:
        fd, tmp_name = tempfile.mkstemp(prefix=f".{target.stem}.", suffix=target.suffix, dir=folder)
    except OSError as exc:
        _remove_if_empty(made)
        raise InputError(f"cannot write {shown_name(target)}: {exc.strerror}") from exc
    os.close(fd)
    tmp = Path(tmp_name)
    _WRITING[str(tmp)] = shown_name(target)
    try:
        try:
            yield tmp
        except OSError as exc:
            raise _write_failed(target, exc) from exc
        if not tmp.exists() or tmp.stat().st_size == 0:
            raise InputError(f"nothing was written to {target}")
        # mkstemp makes the file 0600; give it the mode a plain open() would (or the replaced file's)
        try:
            mode = target.stat().st_mode & 0o7777
        except FileNotFoundError:
            mode = 0o666 & ~_umask()
        os.chmod(tmp, mode)
        try:
            fsync_path(tmp)
            os.replace(tmp, target)
        except OSError as exc:
            raise _write_failed(target, exc) from exc
        fsync_dir(folder)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        _remove_if_empty(made)
        raise
    finally:
        _WRITING.pop(str(tmp), None)


def _missing_folders(folder: Path) -> list[Path]:
    """The folders of `folder`'s path that do not exist yet, deepest first (what mkdir(parents) makes)."""
    missing = []
    for p in (folder, *folder.parents):
        if os.path.lexists(p):
            break
        missing.append(p)
    return missing


def _remove_if_empty(folders: list[Path]) -> None:
    """Remove the folders this write made (deepest first) that are still empty: a write that failed
    (a full disk) leaves no empty output folder behind. A folder that existed before is never in the
    list, and one that holds anything (another write's file) is kept (rmdir removes empty ones only)."""
    for p in folders:
        try:
            p.rmdir()
        except OSError:
            return


#: errors of a write that the disk refused (full, over quota, file-size limit, read-only, failing): said
#: as "cannot write <the user's file>: ...", never naming the hidden temporary file being written
WRITE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS, errno.EIO})


#: temporary file being written (str) -> the user's file it becomes: a writer handed a temporary path
#: (Outputs.writing, then save_camera's own atomic write) still names the user's file in its errors
_WRITING: dict[str, Path] = {}


def shown_name(path: str | os.PathLike) -> Path:
    """The user's name for `path`: the file it will be renamed onto if it is a temporary file of
    :func:`atomic_path` being written, else `path` itself."""
    return _WRITING.get(str(path), Path(path))


def _write_failed(target: Path, exc: OSError) -> BaseException:
    """The error to raise for `exc` while writing `target`: an InputError naming the user's file when
    the disk refused the write (:data:`WRITE_ERRNOS`), else `exc` itself (some other fault, as it is)."""
    if exc.errno in WRITE_ERRNOS:
        return InputError(f"cannot write {shown_name(target)}: {exc.strerror or exc}")
    return exc


def fsync_path(path: str | os.PathLike) -> None:
    """Put the file's bytes on the disk (fsync): renamed before that, a power cut can leave it empty."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_dir(folder: str | os.PathLike) -> None:
    """Put a rename in `folder` on the disk (fsync of the folder). Where folders cannot be opened
    (Windows) or synced (some file systems) this does nothing: the rename itself stays atomic."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def check_writable(path: str | os.PathLike, folder: bool = False) -> None:
    """InputError now, before a long run, if the file `path` (or, with
    `folder`, files inside the folder `path`) could not be written later.
    Creates missing parent folders, as writing would; writes nothing else."""
    target = Path(path)
    where = target if folder else (target.parent if str(target.parent) else Path("."))
    if folder and target.exists() and not target.is_dir():
        raise InputError(f"{target} is a file, expected a folder")
    if not folder and target.is_dir():
        raise InputError(f"{target} is a folder, expected a file name")
    blocker = next((p for p in (where, *where.parents) if p.exists() and not p.is_dir()), None)
    if blocker is not None:
        raise InputError(f"cannot write {target}: {blocker} is a file, not a folder")
    try:
        where.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create folder {where}: {exc.strerror}") from exc
    try:
        fd, probe = tempfile.mkstemp(prefix=".markercli-probe.", dir=where)
    except OSError as exc:
        raise InputError(f"cannot write {target}: {exc.strerror}") from exc
    os.close(fd)
    os.unlink(probe)


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write `data` to `path` atomically; returns the final path."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write `text` (UTF-8) to `path` atomically; returns the final path."""
    return atomic_write_bytes(path, text.encode("utf-8"))
