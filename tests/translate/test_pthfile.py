"""The torch-free .pth reader, against files torch.save itself writes."""

from __future__ import annotations

from collections import OrderedDict

import numpy as np
import pytest
import torch

from sketchify.translate.pthfile import PthError, read_state_dict

FORMATS = pytest.mark.parametrize("zipped", [True, False], ids=["zip", "legacy"])


def _tensors() -> dict[str, torch.Tensor]:
    torch.manual_seed(0)
    base = torch.randn(4, 5)
    return {
        "conv.weight": torch.randn(8, 3, 7, 7),
        "half": torch.randn(6).half(),
        "double": torch.randn(2, 2).double(),
        "long": torch.arange(5),
        "byte": torch.arange(7, dtype=torch.uint8),
        "flag": torch.tensor([True, False]),
        "scalar": torch.tensor(7),  # num_batches_tracked
        "empty": torch.zeros(0, 3),
        "columns": base[:, 1:3],  # a strided view of another tensor's storage
        "transposed": base.t(),
        "row": base[2],
    }


@FORMATS
def test_every_tensor_comes_back_as_saved(tmp_path, zipped):
    tensors = _tensors()
    path = tmp_path / "state.pth"
    torch.save(OrderedDict(tensors), path, _use_new_zipfile_serialization=zipped)
    got = read_state_dict(path)
    assert list(got) == list(tensors)
    for key, want in tensors.items():
        assert got[key].shape == tuple(want.shape), key
        assert got[key].dtype == want.numpy().dtype, key
        assert np.array_equal(got[key], want.numpy()), key
        assert got[key].flags.c_contiguous


@FORMATS
def test_a_wrapped_state_dict_keeps_its_other_entries(tmp_path, zipped):
    path = tmp_path / "ckpt.pth"
    torch.save({"state_dict": {"w": torch.ones(2)}, "epoch": 3, "names": ["a", "b"]}, path,
               _use_new_zipfile_serialization=zipped)  # fmt: skip
    got = read_state_dict(path)
    assert got["epoch"] == 3 and got["names"] == ["a", "b"]
    assert np.array_equal(got["state_dict"]["w"], np.ones(2, np.float32))


class _Runs:
    def __reduce__(self):
        return (print, ("this must never run",))


@FORMATS
def test_pickles_that_would_run_code_are_refused(tmp_path, zipped, capsys):
    path = tmp_path / "code.pth"
    torch.save({"w": torch.ones(1), "x": _Runs()}, path, _use_new_zipfile_serialization=zipped)
    with pytest.raises(PthError, match="refusing to unpickle"):
        read_state_dict(path)
    assert "must never run" not in capsys.readouterr().out


@FORMATS
def test_truncated_and_foreign_files_are_refused(tmp_path, zipped):
    path = tmp_path / "state.pth"
    torch.save(_tensors(), path, _use_new_zipfile_serialization=zipped)
    cut = tmp_path / "cut.pth"
    cut.write_bytes(path.read_bytes()[: -40])
    with pytest.raises(PthError):
        read_state_dict(cut)
    other = tmp_path / "notes.pth"
    other.write_bytes(b"not a checkpoint at all")
    with pytest.raises(PthError):
        read_state_dict(other)
