"""Output folders: written aside, sealed, swapped into place; only our own files are ever replaced.

Every folder we write carries the marker file ``.rhao-bench-output``, which lists every file written with its
sha256 (`seal_output_folder`).  An existing ``--out`` folder is replaced only if it is empty, or carries this
version's marker and holds nothing else (no file the marker does not list, none changed since); anything else
is refused with `UsageError`, naming what is not ours: we never delete what we did not write.  The new folder is
written aside and swapped into place in one step (`replace_folder`), so ``--out`` is the old folder or the new
one at every moment (`OutputFolder`).
"""

from __future__ import annotations

import ctypes
import errno
import hashlib
import json
import os
import shutil
import stat
import tempfile
from pathlib import Path

from .errors import UsageError
from .signals import signals_held

MARKER = ".rhao-bench-output"
MARKER_FORMAT = 2                                  # 2: the marker lists every file written, with its sha256
MARKER_MAX_BYTES = 1 << 20



def _sha256_file(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _read_marker(folder: Path) -> dict | None:
    """The marker of `folder` as written by this version (tool, format, files), or None."""
    marker = folder / MARKER
    try:
        if not stat.S_ISREG(marker.lstat().st_mode) or marker.lstat().st_size > MARKER_MAX_BYTES:
            return None
        doc = json.loads(marker.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(doc, dict) or doc.get("tool") != "rhao-bench" or doc.get("format") != MARKER_FORMAT:
        return None
    files = doc.get("files")
    if not isinstance(files, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in files.items()):
        return None
    return doc


def is_output_folder(folder: Path) -> bool:
    """Does `folder` carry the output marker of this version of rhao-bench?"""
    return _read_marker(folder) is not None


def foreign_entries(folder: Path) -> list[str]:
    """The entries of our output folder `folder` that rhao-bench did not write: not named in its marker, not a
    regular file, or changed since (their sha256 differs).  The marker itself is ours."""
    files = (_read_marker(folder) or {}).get("files", {})
    foreign = []
    for entry in sorted(folder.iterdir()):
        if entry.name == MARKER:
            continue
        info = entry.lstat()
        if entry.name not in files or not stat.S_ISREG(info.st_mode):
            foreign.append(entry.name + ("/" if stat.S_ISDIR(info.st_mode) else ""))
        elif _sha256_file(entry) != files[entry.name]:
            foreign.append(f"{entry.name} (changed since rhao-bench wrote it)")
    return foreign


def check_output_folder(out: Path, option: str = "--out") -> None:
    """Refuse (`UsageError`) an `out` that exists and is not ours to replace: not a folder, around the current
    folder, unmarked (or marked by another version), or holding anything rhao-bench did not write (named).
    A new or empty folder is fine."""
    shown = f"{option} {out}"
    if out.is_symlink() or (out.exists() and not out.is_dir()):
        raise UsageError(f"{shown}: is not a folder; allowed a new folder or an output folder of rhao-bench")
    resolved = out.resolve()
    cwd = Path.cwd().resolve()
    if resolved == cwd or resolved in cwd.parents:
        raise UsageError(f"{shown}: is or contains the current folder, and the output folder is replaced as a "
                         "whole; allowed a folder outside it")
    if not out.is_dir() or not any(out.iterdir()):
        return
    if not is_output_folder(out):
        raise UsageError(f"{shown}: {resolved} exists and is not an output folder of this version of rhao-bench "
                         f"(no {MARKER} file of format {MARKER_FORMAT}); nothing was changed: choose a new folder, "
                         "or empty it yourself")
    foreign = foreign_entries(out)
    if foreign:
        more = f" and {len(foreign) - 5} more" if len(foreign) > 5 else ""
        raise UsageError(f"{shown}: {resolved} holds what rhao-bench did not write ({', '.join(foreign[:5])}{more}), "
                         "and the folder is replaced as a whole; nothing was changed: move them out, or choose a new "
                         "folder")


def new_output_folder(out: Path) -> Path:
    """A fresh temporary sibling of `out` to write the outputs into, with the marker and the umask's mode."""
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    umask = os.umask(0)
    os.umask(umask)
    tmp.chmod(0o777 & ~umask)                      # mkdtemp makes 0700; an output folder is an ordinary folder
    _write_marker(tmp, {})
    return tmp


def _write_marker(folder: Path, files: dict[str, str]) -> None:
    (folder / MARKER).write_text(json.dumps({"tool": "rhao-bench", "format": MARKER_FORMAT, "files": files},
                                            indent=1, sort_keys=True) + "\n")


def seal_output_folder(folder: Path) -> None:
    """Record in the marker every file now in `folder` with its sha256: what a later run may replace."""
    _write_marker(folder, {p.name: _sha256_file(p) for p in sorted(folder.iterdir())
                           if p.name != MARKER and stat.S_ISREG(p.lstat().st_mode)})


RENAME_EXCHANGE = 2                                # linux/fs.h
AT_FDCWD = -100


def exchange_folders(a: Path, b: Path) -> bool:
    """Swap the folders `a` and `b` in one step (Linux renameat2 RENAME_EXCHANGE); False where unsupported."""
    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except (AttributeError, OSError):
        return False
    if renameat2(AT_FDCWD, os.fsencode(a), AT_FDCWD, os.fsencode(b), RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP):   # a filesystem or kernel without it
        return False
    raise OSError(err, os.strerror(err), str(b))



def replace_folder(tmp: Path, out: Path) -> None:
    """Move the complete `tmp` into place as `out`; an existing `out` is replaced only if it is ours.

    The swap is one step: `out` is the old folder or the new one at every moment, even if a signal or a crash
    comes in between.  Where renameat2's exchange is missing, the two renames run with the signals held, so
    only SIGKILL (or a power cut) between them can leave `out` missing (the old folder is then at `tmp`'s
    name, ``.OUT.old-*``).  The old folder ends at `tmp`'s path and is deleted; what cannot be deleted stays
    there.  Whether `out` is the new folder after an interruption: `OutputFolder.in_place`."""
    check_output_folder(out)
    seal_output_folder(tmp)
    if not out.exists():
        tmp.rename(out)
        return
    if not exchange_folders(tmp, out):
        aside = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
        with signals_held():
            try:
                out.rename(aside / out.name)
            except BaseException:
                aside.rmdir()
                raise
            try:
                tmp.rename(out)
            except BaseException:
                (aside / out.name).rename(out)
                aside.rmdir()
                raise
            aside.rename(tmp)
    shutil.rmtree(tmp, ignore_errors=True)


class OutputFolder:
    """The new output folder of `out`: written aside in `folder`, moved into place by `commit`.

    `in_place` says, from the files themselves, whether `out` is now the new folder (after an interruption at
    any moment); `discard` removes what is left aside (the unfinished new folder, or the old one)."""

    def __init__(self, out: Path):
        self.out = out
        self.folder = new_output_folder(out)
        info = self.folder.stat()
        self._id = (info.st_dev, info.st_ino)

    def commit(self) -> None:
        replace_folder(self.folder, self.out)

    @property
    def in_place(self) -> bool:
        try:
            info = self.out.lstat()
        except OSError:
            return False
        return (info.st_dev, info.st_ino) == self._id

    def discard(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)
