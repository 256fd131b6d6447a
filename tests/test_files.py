"""Atomic result files: a failed write leaves the old file and no temporary one."""
import pytest

from roscom_opt.experiments.files import save_model_atomic


def test_atomic_model_save_leaves_no_temp_file_on_failure(tmp_path):
    class Broken:
        def save(self, path):
            open(path, "wb").write(b"partial")
            raise RuntimeError("disk full")

    target = tmp_path / "model.zip"
    target.write_bytes(b"old")
    with pytest.raises(RuntimeError):
        save_model_atomic(Broken(), target)
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["model.zip"]
