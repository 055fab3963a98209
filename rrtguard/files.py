"""Writing result files safely: atomic replaces under unique temporary names, and the lock on a campaign folder;
reading .npz data files safely (``read_npz``: headers first, as data only).

``atomic_write(path, data)`` writes ``data`` to a temporary file next to ``path`` whose name no other writer uses
(``.NAME.PID.RANDOM.tmp``), fsyncs it and renames it over ``path``: a reader sees the old file or the new one,
never half of one, and two processes writing the same path both succeed (the last rename wins) instead of one
renaming the other's temporary file away (issue 26: ``.campaign.png.tmp.png`` tracebacks when two campaigns
shared a folder).  ``atomic_savefig`` does the same for a matplotlib figure.

``FolderLock(folder)`` holds an exclusive ``flock`` on ``folder/.campaign.lock`` while a campaign writes there; a
second campaign on the same folder (another process, or this one) gets ``FolderBusy`` at once, naming the PID and
host that hold it.  The lock dies with its holder (the kernel drops it when the process ends, however it ends), so
a killed campaign never leaves a stale lock; the file itself stays (removing it would let two holders lock two
different files).  Children forked by ``rrtguard.isolated`` close the lock's descriptor at once, so a user's
function never keeps a folder locked.  ``flock`` on a network file system may lock only per host.
"""
from __future__ import annotations

import os
import secrets
import socket
import stat
import time
from pathlib import Path

__all__ = ["regular_file", "npy_header", "read_npz", "BadNpz", "atomic_write", "atomic_savefig", "unique_tmp",
           "remove_stale_tmp", "FolderLock", "FolderBusy", "LOCK_NAME"]

LOCK_NAME = ".campaign.lock"


def regular_file(path, kind: str, missing: str | None = None) -> os.stat_result:
    """``os.stat`` of a file about to be read, a ValueError ``"{path}: ..."`` otherwise: stat before open, so a
    FIFO, a device or a directory never blocks or is read as a ``kind`` (e.g. "model file")."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise ValueError(f"{path}: {missing or kind + ' not found'}") from None
    except OSError as exc:
        raise ValueError(f"{path}: cannot read the {kind} ({exc.strerror or exc})") from None
    if not stat.S_ISREG(st.st_mode):
        raise ValueError(f"{path}: not a regular file (a {kind} must be a file, not a directory, FIFO or device)")
    return st


def npy_header(f) -> tuple[tuple, object]:
    """(shape, dtype) from the header of the .npy member open as ``f``, read before any of its data (a header
    can claim any size); ValueError when it is malformed."""
    import numpy as np

    version = np.lib.format.read_magic(f)
    shape, _, dtype = (np.lib.format.read_array_header_1_0(f) if version == (1, 0) else
                       np.lib.format.read_array_header_2_0(f))
    return shape, dtype


class BadNpz(ValueError):
    """A defect of an .npz data file (the caller names the file around the message)."""


def read_npz(path, size: int, fields: dict, optional: dict, what: str, max_entries: int, max_bytes: int) -> dict:
    """The arrays of the .npz ``path`` (``size`` bytes, from ``regular_file``), read as data only: every member's
    header first (name in ``fields`` or ``optional``, each name -> the dtype kinds allowed; no objects or records;
    at most ``max_entries`` numbers in all), so nothing is allocated for a header that claims 10^15 entries; then
    the values.  Every name of ``fields`` must be there.  ``what`` ("an invariant file") words the messages.
    BadNpz otherwise."""
    import zipfile

    import numpy as np

    if size == 0:
        raise BadNpz("the file is empty")
    if size > max_bytes:
        raise BadNpz(f"{size:,} bytes, more than {what} may have ({max_bytes:,})")
    kinds = {**fields, **optional}
    try:
        with zipfile.ZipFile(path) as zf:
            headers, total = {}, 0
            for info in zf.infolist():
                name = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
                if name not in kinds or not info.filename.endswith(".npy"):
                    raise BadNpz(f"unknown member {info.filename!r}")
                with zf.open(info) as f:
                    try:
                        shape, dtype = npy_header(f)
                    except ValueError as exc:
                        raise BadNpz(f"field {name}: malformed header ({exc})") from None
                if dtype.kind not in kinds[name] or dtype.fields is not None or dtype.hasobject:
                    raise BadNpz(f"field {name}: dtype {dtype} is not allowed here")
                n = int(np.prod(shape, dtype=object))
                total += n * (dtype.itemsize if dtype.kind == "U" else 1)
                if total > max_entries:
                    raise BadNpz(f"field {name}: claims shape {tuple(shape)}; {what} may hold at most "
                                 f"{max_entries:,} numbers in all")
                headers[name] = (tuple(shape), dtype)
            missing = [k for k in fields if k not in headers]
            if missing:
                raise BadNpz(f"missing field{'s' if len(missing) > 1 else ''} {', '.join(missing)}")
    except zipfile.BadZipFile:
        raise BadNpz("not a zip archive (truncated or not an .npz file)") from None
    except (OSError, EOFError, RuntimeError, NotImplementedError) as exc:
        raise BadNpz(f"{type(exc).__name__}: {exc}") from None
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in kinds if k in headers}
    except Exception as exc:   # a data block shorter than its header claims, a CRC error, ...
        raise BadNpz(f"unreadable data ({type(exc).__name__}: {exc})") from None


def unique_tmp(path: Path) -> Path:
    """A temporary name beside ``path`` that no other writer (process or thread) picks: .NAME.PID.RANDOM.tmp."""
    path = Path(path)
    return path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")


def _replace(tmp: Path, path: Path) -> None:
    try:
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write(path, data: bytes | str) -> None:
    """Write ``data`` (text is UTF-8) to ``path`` atomically (module docstring)."""
    path = Path(path)
    tmp = unique_tmp(path)
    raw = data.encode() if isinstance(data, str) else data
    try:
        with open(tmp, "xb") as f:
            f.write(raw)
            f.flush()
            os.fsync(f.fileno())
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _replace(tmp, path)


def atomic_savefig(fig, path, **kw) -> None:
    """``fig.savefig(path)`` atomically: the format comes from ``path``'s suffix, not the temporary name."""
    path = Path(path)
    tmp = unique_tmp(path)
    try:
        fig.savefig(tmp, format=path.suffix.lstrip(".") or "png", **kw)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _replace(tmp, path)


def remove_stale_tmp(folder, names) -> int:
    """Remove the temporary files ``unique_tmp`` made for ``names`` in ``folder`` (left by a writer that was
    killed mid-write); only safe while holding the folder's lock.  Returns how many were removed."""
    n = 0
    for name in names:
        for p in Path(folder).glob(f".{name}.*.tmp"):
            try:
                p.unlink()
                n += 1
            except OSError:
                pass
    return n


class FolderBusy(ValueError):
    """Another campaign holds the folder's lock (message: the folder, its PID and host)."""


class FolderLock:
    """``with FolderLock(folder):`` -- the folder is this process's until the block ends (module docstring).
    Raises ``FolderBusy`` at once when another holder has it; the folder must exist."""

    def __init__(self, folder):
        self.folder = Path(folder)
        self.path = self.folder / LOCK_NAME
        self._fd = None

    def __enter__(self) -> FolderLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()

    def acquire(self) -> FolderLock:
        """Take the lock now, or ``FolderBusy``."""
        try:
            import fcntl
        except ImportError:   # no flock (Windows): unlocked, as before
            return self
        from .isolated import close_in_forked_children

        fd = os.open(self.path, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 512, 0).decode(errors="replace").split()
            os.close(fd)
            who = (f"PID {holder[0]} on {holder[1]} (since {holder[2]})" if len(holder) >= 3 else
                   "another process")
            raise FolderBusy(f"{self.folder}: already in use by {who}, a campaign writing there; wait for it to "
                             f"finish or choose another output folder") from None
        except BaseException:
            os.close(fd)
            raise
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()} {socket.gethostname()} {time.strftime('%Y-%m-%dT%H:%M:%S')}\n".encode(), 0)
        close_in_forked_children(fd)
        self._fd = fd
        return self

    def release(self) -> None:
        """Let the lock go (a no-op when not held)."""
        from .isolated import close_in_forked_children

        if self._fd is not None:
            close_in_forked_children(self._fd, keep=False)
            os.close(self._fd)   # drops the flock; the file stays (module docstring)
            self._fd = None
