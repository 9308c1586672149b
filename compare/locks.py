"""`FolderLock`: an exclusive lock (an open-file-description ``fcntl`` lock on Linux) on ``lock`` in the partial
folder of a running command, opened without following links; a second command on the same folder is refused,
naming the process that holds it.  `is_locked` only looks."""

from __future__ import annotations

import contextlib
import ctypes
import errno
import fcntl
import os
import stat
from pathlib import Path

from .errors import UsageError


class FolderInUse(UsageError):
    """The folder is locked by another live process, `pid`."""

    def __init__(self, message: str, pid: str):
        super().__init__(message)
        self.pid = pid


class _Flock(ctypes.Structure):
    """struct flock (Linux): the whole-file record lock of `fcntl` F_OFD_SETLK / F_OFD_GETLK."""
    _fields_ = [("l_type", ctypes.c_short), ("l_whence", ctypes.c_short), ("l_start", ctypes.c_int64),
                ("l_len", ctypes.c_int64), ("l_pid", ctypes.c_int32)]


_OFD = hasattr(fcntl, "F_OFD_SETLK")              # open-file-description locks: Linux >= 3.15


def _lock(fd: int) -> bool:
    """Take the exclusive lock of the open file `fd` without waiting; False if another holds it."""
    try:
        if _OFD:
            fcntl.fcntl(fd, fcntl.F_OFD_SETLK, bytes(_Flock(fcntl.F_WRLCK, os.SEEK_SET, 0, 0, 0)))
        else:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as exc:
        if exc.errno in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
            return False
        raise
    return True


def _held(fd: int) -> bool:
    """Does another open file hold the lock of `fd`'s file?  Asked without taking it where the system can
    (F_OFD_GETLK); elsewhere by a shared lock taken and dropped at once, which writes nothing."""
    if _OFD:
        got = _Flock.from_buffer_copy(fcntl.fcntl(fd, fcntl.F_OFD_GETLK,
                                                  bytes(_Flock(fcntl.F_WRLCK, os.SEEK_SET, 0, 0, 0))))
        return got.l_type != fcntl.F_UNLCK
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError:
        return True
    fcntl.flock(fd, fcntl.LOCK_UN)
    return False


_LOCK_FLAGS = os.O_NOFOLLOW | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0)
# The open lock files of this process.  A lock belongs to its open file, which a forked process shares (a method's
# process, a pool's worker): each child closes these at once, so that no child, alive or dying, holds a folder
# that its parent has released (`os.register_at_fork`)
_HELD: set[int] = set()


def _forget_locks() -> None:
    for fd in _HELD:
        with contextlib.suppress(OSError):
            os.close(fd)
    _HELD.clear()


os.register_at_fork(after_in_child=_forget_locks)


def _owner(fd: int) -> str:
    return os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"


class FolderLock:
    """An exclusive lock on ``folder/lock``, which holds the owner's PID; `UsageError` if held.

    The file is opened without following a symbolic link and must be a plain file of its own (one link), so
    that no lock ever writes into another file; ``create`` (a new partial folder) makes it with O_EXCL."""

    NAME = "lock"

    def __init__(self, folder: Path):
        self.path = folder / self.NAME
        self.fd: int | None = None

    def acquire(self, create: bool = False) -> FolderLock:
        fd = self._open(create)
        try:
            info = os.fstat(fd)
            if not stat.S_ISREG(info.st_mode) or info.st_nlink != 1:
                raise UsageError(f"{self.path} is not a plain file of its own (a device, FIFO or hard link): "
                                 "refusing to lock the folder with it; delete it if the folder is yours")
            if not _lock(fd):
                owner = _owner(fd)
                raise FolderInUse(f"{self.path.parent} is in use by another compare process (PID {owner}); wait "
                                  "for it to finish, or stop it first", owner)
            os.ftruncate(fd, 0)
            os.pwrite(fd, str(os.getpid()).encode(), 0)
        except BaseException:
            os.close(fd)
            raise
        self.fd = fd
        _HELD.add(fd)
        return self

    def _open(self, create: bool) -> int:
        flags = os.O_RDWR | _LOCK_FLAGS
        try:
            if not create:
                try:
                    return os.open(self.path, flags)
                except FileNotFoundError:          # a partial folder whose lock file was deleted
                    pass
            return os.open(self.path, flags | os.O_CREAT | os.O_EXCL, 0o644)
        except OSError as exc:
            if exc.errno == errno.ELOOP or self.path.is_symlink():
                raise UsageError(f"{self.path} is a symbolic link: refusing to follow it to lock the folder; delete "
                                 "it if the folder is yours") from None
            raise UsageError(f"{self.path} cannot be opened to lock the folder ({exc.strerror})") from None

    def release(self) -> None:
        if self.fd is not None:
            _HELD.discard(self.fd)
            os.close(self.fd)
            self.fd = None


def is_locked(folder: Path) -> str | None:
    """The PID holding `folder`'s lock ("unknown" if it wrote none), or None if no live process holds it.
    Only looks: the lock is not taken, nothing is created or written, and a link is not followed."""
    try:
        fd = os.open(folder / FolderLock.NAME, os.O_RDONLY | _LOCK_FLAGS)
    except OSError:
        return None
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode) or not _held(fd):
            return None
        return _owner(fd)
    except OSError:
        return None
    finally:
        os.close(fd)
