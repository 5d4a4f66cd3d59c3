"""scene_decider.atomic_write: the target is either the old file or the complete new one."""
import pytest

from scene_decider.atomic_write import write_atomically, write_text_atomically


def test_text_write_replaces_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "m.json"
    target.write_text("old")
    assert write_text_atomically(target, "new") == target
    assert target.read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.json"]


def test_failing_writer_keeps_the_old_file(tmp_path):
    target = tmp_path / "w.bin"
    target.write_text("old")

    def half_write(tmp):
        tmp.write_text("half")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        write_atomically(target, half_write)
    assert target.read_text() == "old"


def test_writer_gets_the_temporary_path_with_the_suffix(tmp_path):
    seen = []
    write_atomically(tmp_path / "s.npz", lambda tmp: (seen.append(tmp.name), tmp.write_bytes(b"x")), suffix=".tmp.npz")
    assert seen == ["s.npz.tmp.npz"] and (tmp_path / "s.npz").read_bytes() == b"x"
