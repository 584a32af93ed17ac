"""Safe reading of official YOLOv5 checkpoints (pickled ``models.yolo.Model``) without their code.

A torch zip checkpoint is a zip archive ``<prefix>/data.pkl`` (the pickle), ``<prefix>/data/<key>``
(raw little-endian bytes of each storage), ``<prefix>/version`` and optionally
``<prefix>/byteorder``. Tensors appear in the pickle as ``torch._utils._rebuild_tensor_v2(storage,
offset, size, stride, ...)`` whose ``storage`` is a persistent id ``('storage', <torch
XStorage class>, key, location, numel)``.

:class:`SafeUnpickler` is a ``pickle.Unpickler`` whose ``find_class`` is an allow-list:

* ``models.*`` (YOLOv5's own classes) and ``torch.nn.*`` module classes -> inert stand-ins
  (:class:`Stub` subclasses) that only record constructor arguments and ``__setstate__`` state;
* torch's tensor/parameter rebuild functions -> local re-implementations building CPU tensors
  from the archive's bytes; ``torch.XStorage`` -> dtype markers;
* ``collections.OrderedDict``, ``builtins.set/frozenset``, ``torch.Size``, numpy scalars (stubbed).

Any other global (``os.system``, ``builtins.eval``, ``subprocess.Popen`` …) raises
:class:`~rp.errors.WeightsError` before it can be called, so nothing in the file is executed.
"""

from __future__ import annotations

import collections
import io
import pickle
import zipfile
from pathlib import Path
from typing import Any

import torch

from roadside_perception.errors import WeightsError

_STORAGE_DTYPES: dict[str, torch.dtype] = {
    "HalfStorage": torch.float16,
    "FloatStorage": torch.float32,
    "DoubleStorage": torch.float64,
    "BFloat16Storage": torch.bfloat16,
    "LongStorage": torch.int64,
    "IntStorage": torch.int32,
    "ShortStorage": torch.int16,
    "CharStorage": torch.int8,
    "ByteStorage": torch.uint8,
    "BoolStorage": torch.bool,
}
_STUB_PREFIXES = ("models.", "torch.nn.modules.", "torch.nn.")
_STUB_EXACT = {
    ("numpy.core.multiarray", "scalar"),
    ("numpy._core.multiarray", "scalar"),
    ("numpy", "dtype"),
}


class Stub:
    """Inert stand-in for a pickled class: stores arguments and state, runs nothing."""

    stub_qualname = "Stub"

    def __new__(cls, *args: Any, **kwargs: Any) -> Stub:
        obj = super().__new__(cls)
        obj.__dict__["_stub_args"] = args
        return obj

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.__dict__["_stub_args"] = args

    def __setstate__(self, state: Any) -> None:
        if isinstance(state, tuple) and len(state) == 2 and isinstance(state[0], dict | None):
            state, slots = state
            if isinstance(slots, dict):
                self.__dict__.update(slots)
        if isinstance(state, dict):
            self.__dict__.update(state)
        elif state is not None:
            self.__dict__["_stub_state"] = state

    def __repr__(self) -> str:
        return f"<stub {self.stub_qualname}>"


class _StorageKind:
    def __init__(self, name: str) -> None:
        self.name = name
        self.dtype = _STORAGE_DTYPES[name]


class _StorageRef:
    """Bytes of one ``data/<key>`` record, interpreted with ``dtype``."""

    def __init__(self, storage: torch.UntypedStorage, dtype: torch.dtype, key: str) -> None:
        self.storage = storage
        self.dtype = dtype
        self.key = key


def _rebuild_tensor_v2(
    storage: Any, offset: int, size: Any, stride: Any, requires_grad: Any = False,
    backward_hooks: Any = None, metadata: Any = None,
) -> torch.Tensor:
    if not isinstance(storage, _StorageRef):
        raise WeightsError(f"tensor rebuild: storage {type(storage).__name__!r} is not from "
                           "the archive")
    t = torch.empty((0,), dtype=storage.dtype)
    itemsize = t.element_size()
    need = (offset + sum((s - 1) * st for s, st in zip(size, stride, strict=True)) + 1) * itemsize
    if all(s > 0 for s in size) and need > storage.storage.nbytes():
        raise WeightsError(f"tensor in data/{storage.key}: needs {need} bytes, record has "
                           f"{storage.storage.nbytes()} (truncated archive?)")
    return t.set_(storage.storage, int(offset), tuple(size), tuple(stride))


def _rebuild_parameter(data: Any, requires_grad: Any = False, backward_hooks: Any = None,
                       *state: Any) -> Any:
    return data


_FUNCTIONS: dict[tuple[str, str], Any] = {
    ("torch._utils", "_rebuild_tensor_v2"): _rebuild_tensor_v2,
    ("torch._utils", "_rebuild_parameter"): _rebuild_parameter,
    ("torch._utils", "_rebuild_parameter_with_state"): _rebuild_parameter,
    ("collections", "OrderedDict"): collections.OrderedDict,
    ("builtins", "set"): set,
    ("__builtin__", "set"): set,
    ("builtins", "frozenset"): frozenset,
    ("__builtin__", "frozenset"): frozenset,
    ("torch", "Size"): torch.Size,
}


class SafeUnpickler(pickle.Unpickler):
    """Allow-listing unpickler for the ``data.pkl`` of a torch zip archive (module docstring)."""

    def __init__(self, data: bytes, archive: zipfile.ZipFile, prefix: str, source: str) -> None:
        super().__init__(io.BytesIO(data))
        self._archive = archive
        self._prefix = prefix
        self._source = source
        self._storages: dict[str, torch.UntypedStorage] = {}
        self._stubs: dict[tuple[str, str], type] = {}

    def find_class(self, module: str, name: str) -> Any:
        key = (module, name)
        if key in _FUNCTIONS:
            return _FUNCTIONS[key]
        if module == "torch" and name in _STORAGE_DTYPES:
            return _StorageKind(name)
        if module.startswith(_STUB_PREFIXES) or key in _STUB_EXACT:
            if key not in self._stubs:
                self._stubs[key] = type(name, (Stub,), {"__module__": module,
                                                        "stub_qualname": f"{module}.{name}"})
            return self._stubs[key]
        raise WeightsError(
            f"{self._source}: refused pickled global {module}.{name!s} (not a YOLOv5 model, "
            "torch.nn module or tensor; the file may be unsafe)"
        )

    def persistent_load(self, pid: Any) -> Any:
        if not (isinstance(pid, tuple) and len(pid) >= 3 and pid[0] == "storage"):
            raise WeightsError(f"{self._source}: unexpected persistent id {pid!r}")
        kind, key = pid[1], str(pid[2])
        if not isinstance(kind, _StorageKind):
            raise WeightsError(f"{self._source}: storage type {kind!r} is not a torch storage")
        if key not in self._storages:
            try:
                raw = self._archive.read(f"{self._prefix}data/{key}")
            except KeyError as err:
                raise WeightsError(f"{self._source}: record data/{key} missing") from err
            self._storages[key] = (
                torch.UntypedStorage.from_buffer(raw, dtype=torch.uint8)
                if raw else torch.UntypedStorage(0)
            )
        return _StorageRef(self._storages[key], kind.dtype, key)


def read_zip_pickle(path: Path) -> Any:
    """Unpickle a torch zip archive with :class:`SafeUnpickler`; WeightsError on any failure."""
    try:
        with zipfile.ZipFile(path) as archive:
            pkl = [n for n in archive.namelist() if n.endswith("data.pkl")]
            if len(pkl) != 1:
                raise WeightsError(f"{path}: expected one data.pkl in the archive, found {pkl!r}")
            prefix = pkl[0][: -len("data.pkl")]
            names = set(archive.namelist())
            if f"{prefix}byteorder" in names and archive.read(f"{prefix}byteorder") != b"little":
                raise WeightsError(f"{path}: big-endian archive is not supported")
            data = archive.read(pkl[0])
            return SafeUnpickler(data, archive, prefix, str(path)).load()
    except WeightsError:
        raise
    except (zipfile.BadZipFile, EOFError, pickle.UnpicklingError, OSError, ValueError,
            TypeError, AttributeError, IndexError, KeyError, RuntimeError) as err:
        raise WeightsError(f"{path}: cannot read checkpoint archive ({type(err).__name__}: {err})"
                           ) from err


def pickle_globals(data: bytes) -> set[tuple[str, str]]:
    """(module, name) of the GLOBAL/STACK_GLOBAL opcodes of a pickle, read without executing it."""
    import pickletools

    found: set[tuple[str, str]] = set()
    strings: list[str] = []
    for op, arg, _ in pickletools.genops(data):
        if op.name == "GLOBAL":
            mod, _, name = str(arg).partition(" ")
            found.add((mod, name))
        elif op.name in ("SHORT_BINUNICODE", "BINUNICODE", "UNICODE", "BINUNICODE8"):
            strings.append(str(arg))
        elif op.name == "STACK_GLOBAL" and len(strings) >= 2:
            found.add((strings[-2], strings[-1]))
    return found


def module_state_dict(stub: Any, source: str) -> dict[str, torch.Tensor]:
    """Parameters and persistent buffers of a stubbed ``nn.Module`` tree, with dotted names."""
    out: dict[str, torch.Tensor] = {}

    def walk(node: Any, prefix: str) -> None:
        d = getattr(node, "__dict__", {})
        skip = d.get("_non_persistent_buffers_set") or set()
        items = list((d.get("_parameters") or {}).items())
        items += [(k, v) for k, v in (d.get("_buffers") or {}).items() if k not in skip]
        for k, v in items:
            if v is None:
                continue
            if not isinstance(v, torch.Tensor):
                raise WeightsError(f"{source}: {prefix}{k} is a {type(v).__name__}, not a tensor")
            out[prefix + k] = v
        for k, child in (d.get("_modules") or {}).items():
            if child is not None:
                walk(child, f"{prefix}{k}.")

    if not isinstance(stub, Stub):
        raise WeightsError(f"{source}: model entry is {type(stub).__name__!r}, not a module")
    walk(stub, "")
    return out
