"""`compare.outputs` and `compare.csvio`: the CSV format, and the output folders (only ours are ever replaced, the
move into place is old or new at every moment)."""

import hashlib
import json
import os
import stat
from pathlib import Path

import pandas as pd
import pytest

from compare import csvio, outputs
from compare.errors import UsageError
from compare.outputs import MARKER


def test_write_csv_reads_back_exactly(tmp_path):
    df = pd.DataFrame({"a": [1, 2, 3], "x": [0.1, 1 / 3, 1e-300], "y": [2.5e20, -0.0, float("inf")],
                       "s": ["p", "q,r", ""]}, index=[5, 9, 1])
    path = tmp_path / "t.csv"
    csvio.write_csv(df, path)
    assert path.read_bytes() == (b'a,x,y,s\n1,0.10000000000000001,2.5e+20,p\n2,0.33333333333333331,-0,"q,r"\n'
                                 b'3,1e-300,inf,\n')
    back = pd.read_csv(path)
    assert back["x"].tolist() == [0.1, 1 / 3, 1e-300] and back["a"].tolist() == [1, 2, 3]
    assert back["y"].tolist() == [2.5e20, 0.0, float("inf")]



# ---------------------------------------------------------------------------------------------
# Output folders
# ---------------------------------------------------------------------------------------------


def marked(folder: Path, text=None, files=None) -> Path:
    """A folder marked as our output; `files` (name -> content) are written first and listed in the marker."""
    folder.mkdir(parents=True, exist_ok=True)
    for name, content in (files or {}).items():
        (folder / name).write_text(content)
    listed = {name: hashlib.sha256(content.encode()).hexdigest() for name, content in (files or {}).items()}
    (folder / MARKER).write_text(json.dumps({"tool": "rhao-bench", "format": 2, "files": listed}) if text is None
                                 else text)
    return folder


def test_is_output_folder_by_its_marker(tmp_path):
    assert MARKER == ".rhao-bench-output"
    assert outputs.is_output_folder(marked(tmp_path / "a"))
    assert outputs.is_output_folder(marked(tmp_path / "a2", '{"tool": "rhao-bench", "format": 2, "files": {}}'))
    assert not outputs.is_output_folder(marked(tmp_path / "a3", '{"tool": "rhao-bench", "format": 1}'))   # older
    assert not outputs.is_output_folder(marked(tmp_path / "a4", '{"tool": "rhao-bench", "format": 2}'))   # no list
    assert not outputs.is_output_folder(marked(tmp_path / "b", '{"tool": "other", "format": 2, "files": {}}'))
    assert not outputs.is_output_folder(marked(tmp_path / "c", "not json"))
    assert not outputs.is_output_folder(marked(tmp_path / "d", '["tool", "rhao-bench"]'))    # not an object
    assert not outputs.is_output_folder(marked(tmp_path / "e", ""))
    (tmp_path / "f").mkdir()
    assert not outputs.is_output_folder(tmp_path / "f")                                     # empty: not ours
    real = marked(tmp_path / "g")
    (tmp_path / "h").mkdir()
    (tmp_path / "h" / MARKER).symlink_to(real / MARKER)                                    # a link is no marker
    assert not outputs.is_output_folder(tmp_path / "h")
    (tmp_path / "i" / MARKER).mkdir(parents=True)                                          # nor is a folder
    assert not outputs.is_output_folder(tmp_path / "i")


def test_a_folder_of_our_file_names_without_a_marker_is_not_ours(tmp_path):
    """No guessing from names: an unmarked folder holding a report.md and a scenario.toml may be the user's."""
    mine = tmp_path / "mine"
    mine.mkdir()
    for name in ("runs.csv", "report.md", "scenario.toml", "gap.png"):
        (mine / name).write_text("x")
    assert not outputs.is_output_folder(mine)
    with pytest.raises(UsageError, match="is not an output folder of this version of rhao-bench"):
        outputs.check_output_folder(mine)


def test_a_marked_folder_with_files_it_does_not_list_is_refused_naming_them(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = marked(tmp_path / "ours", files={"runs.csv": "1", "report.md": "r"})
    outputs.check_output_folder(out)                                       # as written: ours to replace
    (out / "thesis.tex").write_text("mine")
    (out / "notes").mkdir()
    (out / "report.md").write_text("r, with my notes")                  # one of ours, changed since
    with pytest.raises(UsageError) as info:
        outputs.check_output_folder(out)
    assert "notes/" in str(info.value) and "thesis.tex" in str(info.value) and "report.md (changed" in str(info.value)
    assert "runs.csv" not in str(info.value) and "\n" not in str(info.value)
    (out / "report.md").unlink()
    (out / "report.md").symlink_to(out / "runs.csv")                     # a link of our name is not our file
    assert "report.md" in "".join(outputs.foreign_entries(out))


def test_check_output_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    outputs.check_output_folder(tmp_path / "new")
    (tmp_path / "empty").mkdir()
    outputs.check_output_folder(tmp_path / "empty")
    outputs.check_output_folder(marked(tmp_path / "ours"))
    (tmp_path / "file").write_text("x")
    (tmp_path / "link").symlink_to(tmp_path / "ours")
    theirs = tmp_path / "theirs"
    theirs.mkdir()
    (theirs / "thesis.tex").write_text("x")
    cases = [
        (tmp_path / "file", "--out", f"--out {tmp_path / 'file'}: is not a folder; allowed a new folder or an output "
                                     "folder of rhao-bench"),
        (tmp_path / "link", "--resume", f"--resume {tmp_path / 'link'}: is not a folder; allowed a new folder or an "
                                        "output folder of rhao-bench"),
        (Path("."), "--out", "--out .: is or contains the current folder, and the output folder is replaced as a "
                             "whole; allowed a folder outside it"),
        (tmp_path.parent, "--out", f"--out {tmp_path.parent}: is or contains the current folder, and the output folder "
                                   "is replaced as a whole; allowed a folder outside it"),
    ]
    for out, option, message in cases:
        with pytest.raises(UsageError) as info:
            outputs.check_output_folder(out, option)
        assert str(info.value) == message
    with pytest.raises(UsageError, match=f"{MARKER} file"):
        outputs.check_output_folder(theirs)
    assert (theirs / "thesis.tex").read_text() == "x"


def test_new_output_folder(tmp_path):
    out = tmp_path / "res"
    for mask, mode in ((0o022, 0o755), (0o077, 0o700), (0o002, 0o775)):
        old = os.umask(mask)
        try:
            tmp = outputs.new_output_folder(out)
        finally:
            os.umask(old)
        assert tmp.parent == tmp_path and tmp.name.startswith(".res.tmp-") and tmp.is_dir()
        assert stat.S_IMODE(tmp.stat().st_mode) == mode
        assert json.loads((tmp / MARKER).read_text()) == {"tool": "rhao-bench", "format": 2, "files": {}}
        assert outputs.is_output_folder(tmp) and [p.name for p in tmp.iterdir()] == [MARKER]
    assert not out.exists()


def test_replace_folder_moves_into_place_and_replaces_only_ours(tmp_path):
    out = tmp_path / "res"
    first = outputs.new_output_folder(out)
    (first / "a.csv").write_text("1")
    outputs.replace_folder(first, out)
    assert not first.exists() and (out / "a.csv").read_text() == "1"
    assert json.loads((out / MARKER).read_text())["files"] == {"a.csv": hashlib.sha256(b"1").hexdigest()}
    second = outputs.new_output_folder(out)
    (second / "b.csv").write_text("2")
    outputs.replace_folder(second, out)
    assert sorted(p.name for p in out.iterdir()) == [MARKER, "b.csv"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res"]          # no .res.old-* or .res.tmp-* left
    theirs = tmp_path / "theirs"
    theirs.mkdir()
    (theirs / "data").write_text("keep")
    third = outputs.new_output_folder(theirs)
    with pytest.raises(UsageError, match="is not an output folder of this version of rhao-bench"):
        outputs.replace_folder(third, theirs)
    assert (theirs / "data").read_text() == "keep" and third.is_dir()


@pytest.mark.parametrize("exchange", [True, False])
def test_the_move_into_place_is_old_or_new_and_says_which(exchange, tmp_path, monkeypatch):
    """With renameat2's exchange and without it (two renames with the signals held): `in_place` tells from the
    files whether OUT is the new folder; an interrupted move never leaves OUT missing."""
    if not exchange:
        monkeypatch.setattr(outputs, "exchange_folders", lambda a, b: False)
    out = tmp_path / "res"
    first = outputs.OutputFolder(out)
    (first.folder / "a.csv").write_text("old")
    first.commit()
    second = outputs.OutputFolder(out)
    (second.folder / "a.csv").write_text("new")
    assert not second.in_place
    second.commit()
    assert second.in_place and (out / "a.csv").read_text() == "new"
    second.discard()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res"]
    third = outputs.OutputFolder(out)
    (third.folder / "a.csv").write_text("newer")
    real = Path.rename

    def failing(self, target):                    # the second rename fails: the old folder is put back
        if self == third.folder:
            raise OSError(28, "No space left on device")
        return real(self, target)

    monkeypatch.setattr(outputs, "exchange_folders", lambda a, b: False)
    monkeypatch.setattr(Path, "rename", failing)
    with pytest.raises(OSError):
        third.commit()
    monkeypatch.setattr(Path, "rename", real)
    assert not third.in_place and (out / "a.csv").read_text() == "new"
    third.discard()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res"]



def test_an_old_output_that_cannot_be_fully_removed_does_not_fail_the_replacement(tmp_path, stuck):
    out = tmp_path / "res"
    first = outputs.new_output_folder(out)
    (first / "stuck.csv").write_text("old")
    outputs.replace_folder(first, out)
    second = outputs.new_output_folder(out)
    (second / "new.csv").write_text("new")
    outputs.replace_folder(second, out)
    assert sorted(p.name for p in out.iterdir()) == [MARKER, "new.csv"]
    left = [p for p in tmp_path.iterdir() if p.name != "res"]
    assert len(left) == 1 and left[0].name.startswith(".res.")                     # beside it, not elsewhere
    assert [p.read_text() for p in left[0].rglob("stuck.csv")] == ["old"]


def test_replacing_does_not_use_the_system_temporary_folder(tmp_path, monkeypatch):
    """The old output is moved aside within its own parent (a rename never crosses filesystems), so an
    unusable $TMPDIR does not matter."""
    monkeypatch.setattr(outputs.tempfile, "tempdir", str(tmp_path / "no-such-tmpdir"))
    out = tmp_path / "res"
    outputs.replace_folder(outputs.new_output_folder(out), out)
    tmp = outputs.new_output_folder(out)
    (tmp / "b.csv").write_text("2")
    outputs.replace_folder(tmp, out)
    assert sorted(p.name for p in out.iterdir()) == [MARKER, "b.csv"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res"]
