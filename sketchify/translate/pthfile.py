"""PyTorch ``.pth`` state dicts read without torch, into numpy arrays.

Both formats ``torch.save`` has written: the zip archive (torch >= 1.6: ``<name>/data.pkl`` with
the storages as ``<name>/data/<key>``) and the legacy stream (torch 0.4 to 1.5, PhotoSketch's
``latest_net_G.pth``: a magic number, protocol and system-info pickles, the object pickle, the
list of storage keys, then each storage as an 8-byte element count and its bytes).

The unpickler builds nothing but what a state dict is made of: ``collections.OrderedDict``,
tensors (``torch._utils._rebuild_tensor_v2`` / ``_rebuild_parameter`` over typed storages, as
numpy arrays) and plain containers. Any other global is refused (``PthError``), as
``torch.load(weights_only=True)`` refuses it: an untrusted file cannot run code here. Callers
that get ``PthError`` leave the file to ``torch.load``, which words the refusal.

Used only where torch is absent: the native backend (``backends/engine.py``) loads a ``.pth``
with it so that ``sketchify translate`` never imports torch; wherever torch is loaded anyway
(``checkpoints.py``), ``torch.load(weights_only=True)`` reads the file instead.
"""

from __future__ import annotations

import io
import pickle
import zipfile
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

_MAGIC = 0x1950A86A20F9469CFC6C
_PROTOCOL = 1001
_STORAGES = {  # torch's typed storages -> little-endian numpy dtypes (bfloat16: none in numpy)
    "FloatStorage": "<f4",
    "DoubleStorage": "<f8",
    "HalfStorage": "<f2",
    "LongStorage": "<i8",
    "IntStorage": "<i4",
    "ShortStorage": "<i2",
    "CharStorage": "i1",
    "ByteStorage": "u1",
    "BoolStorage": "?",
}


class PthError(ValueError):
    """Not a state dict this reader can take (refused, truncated, or an unknown layout)."""


class _StorageType:
    def __init__(self, name: str) -> None:
        self.dtype = np.dtype(_STORAGES[name])


class _Storage:
    """A storage named in the pickle, its bytes filled in once read."""

    def __init__(self, dtype: np.dtype, numel: int) -> None:
        self.dtype, self.numel = dtype, numel
        self.array: np.ndarray | None = None


class _View:
    """A legacy storage view: elements [offset, offset + size) of another storage."""

    def __init__(self, base: _Storage, offset: int, size: int) -> None:
        self.base, self.offset, self.size = base, offset, size

    @property
    def array(self) -> np.ndarray | None:
        a = self.base.array
        return None if a is None else a[self.offset : self.offset + self.size]


class _Tensor:
    """``_rebuild_tensor_v2``'s arguments, made an array once the storages are read."""

    def __init__(self, storage, offset: int, size, stride) -> None:
        self.storage, self.offset = storage, int(offset)
        self.size, self.stride = tuple(int(v) for v in size), tuple(int(v) for v in stride)

    def resolve(self) -> np.ndarray:
        data = self.storage.array
        if data is None:
            raise PthError("a tensor's storage is missing from the file")
        if len(self.size) != len(self.stride) or any(v < 0 for v in self.size + self.stride):
            raise PthError("a tensor with a bad shape or stride")
        last = self.offset + sum((n - 1) * s for n, s in zip(self.size, self.stride, strict=True))
        if self.offset < 0 or (all(self.size) and last >= len(data)):
            raise PthError("a tensor reaches past its storage")
        if not all(self.size):
            return np.zeros(self.size, data.dtype)
        view = np.lib.stride_tricks.as_strided(
            data[self.offset :], self.size, [s * data.itemsize for s in self.stride], writeable=False
        )
        return np.array(view, order="C")  # (ascontiguousarray would make a 0-d tensor 1-d)


def _rebuild_tensor_v2(storage, offset, size, stride, requires_grad=False, hooks=None, meta=None):
    return _Tensor(storage, offset, size, stride)


def _rebuild_parameter(data, requires_grad=False, hooks=None):
    return data


_GLOBALS: dict[tuple[str, str], Callable[..., Any]] = {
    ("collections", "OrderedDict"): OrderedDict,
    ("torch._utils", "_rebuild_tensor_v2"): _rebuild_tensor_v2,
    ("torch._utils", "_rebuild_parameter"): _rebuild_parameter,
}


class _Unpickler(pickle.Unpickler):
    def __init__(self, fh, storage: Callable[[tuple], Any]) -> None:
        super().__init__(fh)
        self._storage = storage

    def find_class(self, module: str, name: str) -> Any:
        if module == "torch" and name in _STORAGES:
            return _StorageType(name)
        found = _GLOBALS.get((module, name))
        if found is None:
            raise PthError(f"holds {module}.{name}, not only tensors: refusing to unpickle it")
        return found

    def persistent_load(self, pid: Any) -> Any:
        if not isinstance(pid, tuple) or not pid or pid[0] != "storage":
            raise PthError(f"an unknown persistent id {str(pid)[:40]!r}")
        return self._storage(pid)


def read_state_dict(path: str | Path) -> dict[str, Any]:
    """The file's object with every tensor as a numpy array (a state dict, or a dict holding
    one). Raises PthError for files it cannot or will not read, OSError for unreadable ones."""
    path = Path(path)
    with open(path, "rb") as fh:
        zipped = fh.read(4) == b"PK\x03\x04"
    try:
        obj = _read_zip(path) if zipped else _read_legacy(path)
    except (pickle.UnpicklingError, EOFError, zipfile.BadZipFile, KeyError, TypeError,
            AttributeError, IndexError) as err:  # fmt: skip
        raise PthError(f"not a readable PyTorch checkpoint ({type(err).__name__})") from err
    return _resolved(obj)


def _resolved(obj: Any) -> Any:
    if isinstance(obj, _Tensor):
        return obj.resolve()
    if isinstance(obj, dict):
        return {k: _resolved(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return type(obj)(_resolved(v) for v in obj)
    return obj


def _read_zip(path: Path) -> Any:
    with zipfile.ZipFile(path) as z:
        names = z.namelist()
        pkl = next((n for n in names if n.endswith("/data.pkl") or n == "data.pkl"), None)
        if pkl is None:
            raise PthError("a zip without data.pkl")
        root = pkl[: -len("data.pkl")]
        order = root + "byteorder"
        if order in names and z.read(order).strip() != b"little":
            raise PthError("big-endian storages")
        storages: dict[str, _Storage] = {}

        def storage(pid: tuple) -> _Storage:
            _, stype, key, _location, numel = pid[:5]
            if not isinstance(stype, _StorageType):
                raise PthError("a storage of an unknown type")
            if key not in storages:
                s = storages[key] = _Storage(stype.dtype, int(numel))
                raw = z.read(f"{root}data/{key}")
                if len(raw) < s.numel * s.dtype.itemsize:
                    raise PthError(f"storage {key} is truncated")
                s.array = np.frombuffer(raw, s.dtype, s.numel)
            return storages[key]

        return _Unpickler(io.BytesIO(z.read(pkl)), storage).load()


def _read_legacy(path: Path) -> Any:
    with open(path, "rb") as fh:
        def plain(what: str) -> Any:
            return _Unpickler(fh, lambda pid: _refuse(what)).load()

        if plain("magic number") != _MAGIC:
            raise PthError("not a PyTorch checkpoint (no magic number)")
        if plain("protocol") != _PROTOCOL:
            raise PthError("an unknown legacy protocol")
        info = plain("system info")
        if isinstance(info, dict) and not info.get("little_endian", True):
            raise PthError("big-endian storages")
        storages: dict[str, _Storage] = {}

        def storage(pid: tuple) -> _Storage | _View:
            _, stype, key, _location, numel, view = pid[:6]
            if not isinstance(stype, _StorageType):
                raise PthError("a storage of an unknown type")
            base = storages.setdefault(key, _Storage(stype.dtype, int(numel)))
            if view is not None:
                _view_key, offset, size = view
                return _View(base, int(offset), int(size))
            return base

        obj = _Unpickler(fh, storage).load()
        keys = plain("storage keys")
        for key in keys:
            s = storages.get(key)
            if s is None:
                raise PthError(f"storage {key!r} listed but never used")
            count = int.from_bytes(_exactly(fh, 8), "little")
            s.array = np.frombuffer(_exactly(fh, count * s.dtype.itemsize), s.dtype, count)
        return obj


def _exactly(fh, n: int) -> bytes:
    data = fh.read(n)
    if len(data) != n:
        raise PthError("truncated")
    return data


def _refuse(what: str):
    raise PthError(f"a storage where the {what} should be")
