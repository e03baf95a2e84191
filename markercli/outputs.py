"""The data-safety rule for every file a markercli command writes, in one place.

markercli never overwrites a file it did not make. An output path is refused
(:class:`~markercli.errors.InputError`, exit 2, nothing written) when

- it is one of the run's inputs, or the same file under another name (a
  symbolic or hard link): always, even with ``--force``;
- an output folder is one of the input folders (its outputs would land among,
  and on, the inputs): always;
- it exists and was not made by this command: unless ``--force``.

"Made by this command" is known from a record kept beside the outputs:
``.markercli-outputs.json`` in the output's folder holds, for every file a
command wrote there, the command, the output it belongs to (the YAML that
``gen`` writes beside a PDF names that PDF) and the sha256 of its bytes. A
file is this command's only if the record says so *and* its bytes still have
that hash: a file edited since (a corrected ``size_m``), copied in, renamed or
written by another command counts as the user's. A missing or unreadable
record therefore only ever makes markercli refuse more, never overwrite more.

Every write is atomic (:func:`markercli.fileio.atomic_path`: a temporary file
in the same folder, renamed into place, removed on failure).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from markercli.errors import InputError
from markercli.fileio import atomic_path

#: the record of what markercli wrote in a folder (hidden: never read as an input)
RECORD_NAME = ".markercli-outputs.json"


def _identity(path: str | os.PathLike) -> tuple[int, int] | None:
    """(device, inode) of the file `path` finally points to, or None if there is none."""
    try:
        st = os.stat(path)
    except (OSError, ValueError):
        return None
    return st.st_dev, st.st_ino


def sha256_of(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _folder_of(path: Path) -> Path:
    return path.parent if str(path.parent) else Path(".")


def read_record(folder: str | os.PathLike) -> dict[str, dict]:
    """name -> {command, belongs_to, sha256} for the files markercli wrote in `folder` ({} if none)."""
    try:
        data = json.loads((Path(folder) / RECORD_NAME).read_text(encoding="utf-8"))
        files = data.get("files", {})
        return files if isinstance(files, dict) else {}
    except (OSError, ValueError, AttributeError):
        return {}


#: the lock file beside the record while a command updates it (removed again after)
LOCK_NAME = RECORD_NAME + ".lock"


@contextlib.contextmanager
def _locked(folder: Path, wait_s: float = 5.0) -> Iterator[None]:
    """Hold an exclusive lock on `folder`'s record (two commands updating one record do not lose
    entries): a lock file beside it, through filelock (flock on POSIX, LockFileEx on Windows).
    OSError if it stays taken for `wait_s` (the record is then not updated: safe, never a hang).

    The lock file is removed after release; a command that opened it just before may then lock
    a removed file while a third locks a new one: the worst case is a lost record entry, which
    only ever makes markercli refuse more (see the module doc), never overwrite more."""
    from filelock import FileLock, Timeout

    lock = FileLock(folder / LOCK_NAME, timeout=wait_s)
    try:
        lock.acquire()
    except Timeout as exc:
        raise OSError(f"{folder}: the output record is locked by another command") from exc
    except NotImplementedError as exc:  # a file system without locks
        raise OSError(str(exc)) from exc
    try:
        yield
    finally:
        lock.release()
        with contextlib.suppress(OSError):
            (folder / LOCK_NAME).unlink()


def _save_record(folder: Path, entries: dict[str, dict]) -> None:
    """Add `entries` (name -> entry) to the record in `folder`."""
    try:
        with _locked(folder):
            files = read_record(folder)
            files.update(entries)
            text = json.dumps({"about": "files written by markercli here (so that it replaces only its own "
                               "unchanged outputs); safe to delete", "files": files}, indent=1) + "\n"
            with atomic_path(folder / RECORD_NAME) as tmp:
                tmp.write_text(text, encoding="utf-8")
    except (OSError, InputError):
        pass  # no record: the files count as the user's next time (refused, never lost)


@dataclass
class Outputs:
    """The outputs of one command run. `command`: its name as the user types it
    ("calibrate", "gen", "detect"); `force`: the user allowed replacing their files.

    Give the run's inputs (:meth:`add_inputs`) before writing; then check every
    output up front (:meth:`check`, :meth:`check_folder`) and write it with
    :meth:`writing` / :meth:`write_text`, which check again."""

    command: str
    force: bool = False
    #: record written files at most once a second and at :meth:`flush` (many frames of a video)
    batch: bool = False
    _pending: dict[str, dict[str, dict]] = field(default_factory=dict)
    _read: dict[str, tuple[tuple, dict]] = field(default_factory=dict)  # folder -> (record's stat, files)
    _flushed_at: float = 0.0
    _inputs: dict[tuple[int, int], str] = field(default_factory=dict)
    _input_dirs: dict[tuple[int, int], str] = field(default_factory=dict)

    def add_inputs(self, paths: Iterable[str | os.PathLike | None]) -> None:
        """Files and folders this run reads (None and names that do not exist are ignored)."""
        for p in paths:
            if p is None or str(p) == "" or "://" in str(p):
                continue
            ident = _identity(p)
            if ident is None:
                continue
            (self._input_dirs if os.path.isdir(p) else self._inputs).setdefault(ident, str(p))

    def input_named(self, path: str | os.PathLike) -> str | None:
        """The input that `path` is (under whatever name the user gave it), or None."""
        ident = _identity(path)
        return None if ident is None else self._inputs.get(ident)

    def made_here(self, path: str | os.PathLike, belongs_to: str | None = None) -> bool:
        """True if this command wrote `path` (for `belongs_to`) and it is unchanged since."""
        p = Path(path)
        entry = self._entry(p)
        if not entry or entry.get("command") != self.command or entry.get("belongs_to") != belongs_to:
            return False
        try:
            return p.is_file() and not p.is_symlink() and sha256_of(p) == entry.get("sha256")
        except OSError:
            return False

    def check(self, path: str | os.PathLike, what: str = "", belongs_to: str | None = None) -> None:
        """InputError if writing the file `path` would destroy an input or a file this command did not make."""
        p = Path(path)
        label = f"{what} {p}" if what else str(p)
        src = self.input_named(p)
        if src is not None:
            same = "" if os.path.abspath(src) == os.path.abspath(p) else f" ({src})"
            raise InputError(f"{label}: is an input of this run{same}; writing it would destroy it: choose "
                             "another name")
        if os.path.isdir(p):
            raise InputError(f"{label}: is a folder, expected a file name")
        if not os.path.lexists(p) or self.force or self.made_here(p, belongs_to):
            return
        for_ = f" for {belongs_to}" if belongs_to else ""
        entry = self._entry(p)
        if entry and entry.get("command") == self.command and entry.get("belongs_to") == belongs_to:
            why = f"was changed since `markercli {self.command}` wrote it"
        else:
            why = f"exists and was not made by `markercli {self.command}`{for_}"
        raise InputError(f"{label}: {why}; not overwritten (use --force to replace it, or another name)")

    def check_folder(self, folder: str | os.PathLike, what: str = "") -> None:
        """InputError if the output folder `folder` is one of the input folders, or a file."""
        f = Path(folder)
        label = f"{what} {f}" if what else str(f)
        ident = _identity(f)
        if ident is not None and ident in self._input_dirs:
            raise InputError(f"{label}: is an input folder; outputs would land among (and on) the inputs: "
                             "choose another folder")
        if os.path.lexists(f) and not f.is_dir():
            raise InputError(f"{label}: is a file, expected a folder")

    @contextlib.contextmanager
    def writing(self, path: str | os.PathLike, what: str = "", belongs_to: str | None = None) -> Iterator[Path]:
        """Check `path`, yield a temporary path beside it to write, then rename it into place and record it."""
        target = Path(path)
        self.check(target, what, belongs_to)
        with atomic_path(target) as tmp:
            yield tmp
            self.check(target, what, belongs_to)  # still true at the moment of the rename
        self._note(target, belongs_to)

    def _entry(self, p: Path) -> dict | None:
        folder = os.path.abspath(_folder_of(p))
        if p.name in self._pending.get(folder, {}):
            return self._pending[folder][p.name]
        try:
            st = os.stat(Path(folder) / RECORD_NAME)
            sig = (st.st_ino, st.st_size, st.st_mtime_ns)
        except OSError:
            return None
        cached = self._read.get(folder)
        if cached is None or cached[0] != sig:  # read each record once, not once per file (video frames)
            cached = self._read[folder] = (sig, read_record(folder))
        return cached[1].get(p.name)

    def _note(self, target: Path, belongs_to: str | None) -> None:
        """Remember that this command wrote `target` (its bytes as they are now)."""
        entry = {"command": self.command, "sha256": sha256_of(target)}
        if belongs_to:
            entry["belongs_to"] = belongs_to
        self._pending.setdefault(os.path.abspath(_folder_of(target)), {})[target.name] = entry
        if not self.batch or time.monotonic() - self._flushed_at > 1.0:
            self.flush()

    def flush(self) -> None:
        """Write what was noted into the folders' records."""
        for folder, entries in self._pending.items():
            _save_record(Path(folder), entries)
        self._pending.clear()
        self._flushed_at = time.monotonic()

    def write_text(self, path: str | os.PathLike, text: str, what: str = "", belongs_to: str | None = None) -> Path:
        with self.writing(path, what, belongs_to) as tmp:
            tmp.write_text(text, encoding="utf-8")
        return Path(path)

    def drop_own(self, paths: Iterable[Path]) -> list[Path]:
        """`paths` without the files this command made (and that are unchanged since): a re-run in the
        same folder does not read its own camera.yaml, report or previews as inputs."""
        return [p for p in paths if not self.made_here(p)]
