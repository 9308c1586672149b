"""`compare.locks`: the folder lock (held by its open file, named by its owner's PID, never through a link or a
FIFO) and `is_locked`, which only looks."""

import os
import stat

import pytest

from compare import locks
from compare.errors import UsageError
from compare.locks import FolderInUse, FolderLock

# ---------------------------------------------------------------------------------------------
# The lock
# ---------------------------------------------------------------------------------------------


def test_a_lock_never_acquired_releases_quietly(tmp_path):
    lock = FolderLock(tmp_path)
    assert lock.fd is None and not (tmp_path / "lock").exists()
    lock.release()
    assert lock.fd is None


def test_folder_lock(tmp_path):
    (tmp_path / "lock").write_text("stale 123456789")
    assert locks.is_locked(tmp_path) is None
    assert (tmp_path / "lock").read_text() == "stale 123456789"               # looking writes nothing
    lock = FolderLock(tmp_path).acquire()
    assert lock.path == tmp_path / "lock" and FolderLock.NAME == "lock"
    assert (tmp_path / "lock").read_text() == str(os.getpid())
    assert locks.is_locked(tmp_path) == str(os.getpid())
    with pytest.raises(FolderInUse) as info:
        FolderLock(tmp_path).acquire()
    assert info.value.pid == str(os.getpid()) and isinstance(info.value, UsageError)
    assert str(info.value) == (f"{tmp_path} is in use by another compare process (PID {os.getpid()}); wait for it "
                               "to finish, or stop it first")
    assert locks.is_locked(tmp_path) == str(os.getpid())                     # the refusal did not release it
    lock.release()
    assert lock.fd is None
    lock.release()                                             # twice is fine
    assert locks.is_locked(tmp_path) is None
    again = FolderLock(tmp_path).acquire()                     # free again
    assert again.fd is not None
    again.release()


def test_a_lock_held_without_a_pid_and_a_folder_that_cannot_be_locked(tmp_path):
    lock = FolderLock(tmp_path).acquire()
    os.truncate(tmp_path / "lock", 0)
    try:
        with pytest.raises(FolderInUse) as info:
            FolderLock(tmp_path).acquire()
        assert info.value.pid == "unknown" and "(PID unknown)" in str(info.value)
        assert locks.is_locked(tmp_path) == "unknown"
    finally:
        lock.release()
    with pytest.raises(UsageError) as info:
        FolderLock(tmp_path / "missing").acquire()
    assert str(info.value) == f"{tmp_path / 'missing' / 'lock'} cannot be opened to lock the folder (No such file or " \
                              "directory)"
    with pytest.raises(UsageError, match="cannot be opened"):
        FolderLock(tmp_path).acquire(create=True)                              # a new store's lock must be new


def test_a_lock_that_is_a_link_or_a_fifo_is_refused_and_its_target_untouched(tmp_path):
    target = tmp_path / "precious.txt"
    target.write_text("keep")
    for kind in ("symlink", "hardlink", "fifo"):
        folder = tmp_path / kind
        folder.mkdir()
        if kind == "symlink":
            (folder / "lock").symlink_to(target)
        elif kind == "hardlink":
            os.link(target, folder / "lock")
        else:
            os.mkfifo(folder / "lock")
        with pytest.raises(UsageError) as info:
            FolderLock(folder).acquire()
        assert str(folder / "lock") in str(info.value) and not isinstance(info.value, FolderInUse)
        assert locks.is_locked(folder) is None
        assert target.read_text() == "keep", kind
        if kind == "hardlink":
            os.unlink(folder / "lock")



def test_the_lock_file_has_the_ordinary_mode(tmp_path):
    old = os.umask(0o022)
    try:
        lock = FolderLock(tmp_path).acquire()
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "lock").stat().st_mode) == 0o644
    lock.release()


def test_a_lock_owner_that_is_not_text(tmp_path):
    lock = FolderLock(tmp_path).acquire()
    (tmp_path / "lock").write_bytes(b"12\xff\n")
    try:
        with pytest.raises(FolderInUse) as info:
            FolderLock(tmp_path).acquire()
        assert info.value.pid == "12\ufffd"
    finally:
        lock.release()
