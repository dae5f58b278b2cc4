"""Read what a `torch.save` file holds without torch, tensors as their shape and dtype.

A checkpoint's config, metadata and stats are plain pickled containers; its weights are
tensors whose bytes are stored beside the pickle. `read_torch_file(path)` unpickles the
container with an allow-list at least as strict as `torch.load(weights_only=True)`'s (plain
containers, the tensor rebuild functions, storage and dtype names; anything else is refused
before it is called, so nothing in the file runs) and puts a `TensorStub` where each tensor
is, without reading the tensor bytes. The HTTP server checks a checkpoint this way without
importing torch or building its network; a worker then loads the weights with torch.

Both torch formats are read: the zip archive (`<name>/data.pkl`, torch >= 1.6) and the
legacy sequence of pickles. An archive is bounded by what its central directory says before
any member is read (`check_archive`): torch stores its members uncompressed, so a member that
expands far beyond its stored bytes, or a pickle larger than any config, is a zip bomb.
"""

from __future__ import annotations

import _compat_pickle
import codecs
import collections
import pickle
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

__all__ = [
    "LEGACY_MAGIC",
    "MAX_EXPANSION",
    "MAX_PICKLE_BYTES",
    "ZIP_MAGIC",
    "ArchiveTooLarge",
    "TensorStub",
    "UnsafePickleError",
    "check_archive",
    "read_torch_file",
]

ZIP_MAGIC = b"PK\x03\x04"
# torch.serialization.MAGIC_NUMBER, the first pickle of a legacy (non-zip) torch.save file:
# what such a file starts with is pickle.dumps(MAGIC_NUMBER, protocol=2) without its STOP.
_MAGIC_NUMBER = 0x1950A86A20F9469CFC6C
LEGACY_MAGIC = pickle.dumps(_MAGIC_NUMBER, protocol=2)[:-1]
# The bounds of an archive, read from its central directory before any member is: the pickle
# (a config, metadata and stats; the weights are members of their own) at most
# MAX_PICKLE_BYTES; each member, and all of them together, at most MAX_EXPANSION times its
# stored bytes (plus _SLACK_BYTES for tiny members). torch.save stores members uncompressed
# (ratio 1) and float weights barely deflate, while zeros deflate about 1000 to 1.
MAX_PICKLE_BYTES = 256 * 2**20
MAX_EXPANSION = 20
_SLACK_BYTES = 2**20

# The element type of each of torch's storage classes (torch.FloatStorage, ...).
_STORAGE_DTYPES = {
    "DoubleStorage": "float64",
    "FloatStorage": "float32",
    "HalfStorage": "float16",
    "BFloat16Storage": "bfloat16",
    "LongStorage": "int64",
    "IntStorage": "int32",
    "ShortStorage": "int16",
    "CharStorage": "int8",
    "ByteStorage": "uint8",
    "BoolStorage": "bool",
    "ComplexDoubleStorage": "complex128",
    "ComplexFloatStorage": "complex64",
    "UntypedStorage": "uint8",
}
_DTYPES = (
    "float64", "float32", "float16", "bfloat16", "int64", "int32", "int16", "int8", "uint8",
    "bool", "complex128", "complex64", "double", "float", "half", "long", "int", "short",
)  # fmt: skip


class UnsafePickleError(ValueError):
    """The file's pickle references a global outside the allow-list (it could run code)."""

    def __init__(self, name: str) -> None:
        self.name = name
        super().__init__(f"it references {name}")


class ArchiveTooLarge(ValueError):
    """An archive whose members would expand past a bound (a zip bomb); nothing was read."""


@dataclass(frozen=True)
class TensorStub:
    """A tensor of the file: its shape and element type (the data is not read)."""

    shape: tuple[int, ...]
    dtype: str

    def numel(self) -> int:
        n = 1
        for d in self.shape:
            n *= d
        return n


@dataclass(frozen=True)
class _StorageType:
    dtype: str


@dataclass(frozen=True)
class _Storage:
    dtype: str


def _rebuild_tensor(storage: _Storage, offset: int, size: Any, stride: Any, *rest: Any) -> Any:
    return TensorStub(tuple(int(d) for d in size), storage.dtype)


def _rebuild_parameter(data: Any, requires_grad: bool, hooks: Any, *state: Any) -> Any:
    return data


def _rebuild_from_type(func: Any, new_type: Any, args: Any, state: Any) -> Any:
    return func(*args)  # `func` is one of this module's rebuild functions (allow-listed)


def _encode(text: str, encoding: str = "latin1") -> bytes:
    # Protocol-2 pickles store bytes as `_codecs.encode(str, "latin1")`: that and only that.
    if encoding not in ("latin1", "latin-1"):
        raise UnsafePickleError(f"_codecs.encode with encoding {encoding!r}")
    return codecs.encode(text, encoding)


def _device(*args: Any) -> str:
    return ":".join(str(a) for a in args)


_ALLOWED: dict[tuple[str, str], Any] = {
    ("collections", "OrderedDict"): collections.OrderedDict,
    ("builtins", "set"): set,
    ("builtins", "frozenset"): frozenset,
    ("builtins", "bytearray"): bytearray,
    ("builtins", "complex"): complex,
    ("_codecs", "encode"): _encode,
    ("torch._utils", "_rebuild_tensor"): _rebuild_tensor,
    ("torch._utils", "_rebuild_tensor_v2"): _rebuild_tensor,
    ("torch._utils", "_rebuild_parameter"): _rebuild_parameter,
    ("torch._utils", "_rebuild_parameter_with_state"): _rebuild_parameter,
    ("torch._tensor", "_rebuild_from_type_v2"): _rebuild_from_type,
    ("torch", "Size"): tuple,
    ("torch", "device"): _device,
    **{("torch", name): _StorageType(dtype) for name, dtype in _STORAGE_DTYPES.items()},
    ("torch.storage", "UntypedStorage"): _StorageType("uint8"),
    **{("torch", name): name for name in _DTYPES},
}


class _Unpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> Any:
        # Protocol-2 pickles name builtins as Python 2 did (`__builtin__.set`).
        if (module, name) in _compat_pickle.NAME_MAPPING:
            module, name = _compat_pickle.NAME_MAPPING[(module, name)]
        module = _compat_pickle.IMPORT_MAPPING.get(module, module)
        try:
            return _ALLOWED[(module, name)]
        except KeyError:
            raise UnsafePickleError(f"{module}.{name}") from None

    def persistent_load(self, pid: Any) -> Any:
        # ("storage", storage type, key, location, size[, view metadata])
        if not (isinstance(pid, tuple) and pid and pid[0] == "storage" and len(pid) >= 5):
            raise pickle.UnpicklingError(f"unexpected persistent id {pid!r}")
        storage_type = pid[1]
        dtype = storage_type.dtype if isinstance(storage_type, _StorageType) else "uint8"
        return _Storage(dtype)


def _unpickle(data: IO[bytes]) -> Any:
    return _Unpickler(data).load()


def _expansion_bound(stored_bytes: int) -> int:
    return stored_bytes * MAX_EXPANSION + _SLACK_BYTES


def check_archive(archive: zipfile.ZipFile) -> None:
    """Raise `ArchiveTooLarge` unless every member and their total stay within the bounds
    (see MAX_PICKLE_BYTES, MAX_EXPANSION); only the central directory is read."""
    members = archive.infolist()
    for member in members:
        if member.filename.endswith("/data.pkl") and member.file_size > MAX_PICKLE_BYTES:
            raise ArchiveTooLarge(
                f"its pickle {member.filename!r} expands to {member.file_size} bytes; the "
                f"bound is {MAX_PICKLE_BYTES} bytes (the weights are members of their own)"
            )
        if member.file_size > _expansion_bound(member.compress_size):
            raise ArchiveTooLarge(
                f"member {member.filename!r} expands to {member.file_size} bytes from "
                f"{member.compress_size}; the bound is {MAX_EXPANSION} times its stored bytes "
                "(torch.save stores members uncompressed): a zip bomb"
            )
    expanded = sum(m.file_size for m in members)
    stored = sum(m.compress_size for m in members)
    if expanded > _expansion_bound(stored):
        raise ArchiveTooLarge(
            f"its members expand to {expanded} bytes from {stored}; the bound is "
            f"{MAX_EXPANSION} times the stored bytes (torch.save stores members uncompressed)"
        )


def read_torch_file(path: str | Path) -> Any:
    """The object `torch.save` wrote to `path`, with `TensorStub`s for its tensors.

    Raises `UnsafePickleError` for a global outside the allow-list (nothing was called),
    `ArchiveTooLarge` for an archive past the bounds (nothing was read),
    `pickle.UnpicklingError`, `zipfile.BadZipFile`, `EOFError` or `ValueError` for a file
    that is not a torch.save file, and `OSError` when it cannot be read.
    """
    path = Path(path)
    with open(path, "rb") as f:
        head = f.read(len(LEGACY_MAGIC))
        f.seek(0)
        if head.startswith(ZIP_MAGIC):
            with zipfile.ZipFile(f) as archive:
                check_archive(archive)
                names = [n for n in archive.namelist() if n.endswith("/data.pkl")]
                if len(names) != 1:
                    raise ValueError(f"expected one */data.pkl in the archive; found {names}")
                with archive.open(names[0]) as pkl:
                    return _unpickle(pkl)  # streamed: the pickle is never held whole
        if head == LEGACY_MAGIC:
            for _ in range(3):  # magic number, protocol version, system info
                _unpickle(f)
            return _unpickle(f)
    raise ValueError("neither a torch.save zip archive nor a legacy torch.save file")
