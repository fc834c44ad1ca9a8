"""Reading back an ``.npz`` archive (measurement logs, ray-tracing cache entries) as untrusted input.

``np.load`` trusts the archive: a member's header may declare 10^12 elements (a MemoryError), a text file
named ``.npz`` gets numpy's "load it unsafely with allow_pickle" hint, and a damaged deflate stream is a
``zlib.error`` traceback. Here every member's npy header is read first and its name, dtype, shape and
size are checked against what the caller expects before an array is allocated; the data must fill the
member exactly; nothing is unpickled; and any damage is one error line naming the file.
"""

from __future__ import annotations

import math
import struct
import zipfile
import zlib
from pathlib import Path

import numpy as np
from numpy.lib import format as npy_format

from . import limits
from ._io import check_regular_file
from .errors import SkyharvestError

_PLAIN_KINDS = "biufcUS"  # numbers and fixed-width strings; never objects, records or sub-arrays
_MAX_MEMBERS = 64
_DAMAGE = (OSError, EOFError, ValueError, TypeError, KeyError, zipfile.BadZipFile, zlib.error, NotImplementedError,
           RuntimeError, struct.error, OverflowError, SyntaxError, MemoryError)
_KIND_NAMES = {"b": "boolean", "i": "integer", "u": "unsigned integer", "f": "float", "c": "complex",
               "U": "string", "S": "byte string"}


def read_npz(path: str | Path, what: str, members: dict[str, tuple[str | None, int | tuple[int, ...] | None]], *,
             error: type[SkyharvestError] = SkyharvestError) -> dict[str, np.ndarray]:
    """The arrays of the archive at ``path``, which must hold exactly the members ``members`` names.

    ``members``: name -> (dtype kinds allowed, as numpy's ``dtype.kind`` letters, or None for any plain
    kind; the number of dimensions, or the exact shape, or None). Anything else is one ``error`` line
    starting with ``"{what} {path}"`` and naming the member.
    """
    path = Path(path)
    where = f"{what} {path}"
    if not path.exists() and not path.is_symlink():
        raise error(f"{where}: not found")
    try:
        check_regular_file(path, what)
    except SkyharvestError as exc:  # "{path}: unreadable {what} (a FIFO ...)" -> "{what} {path}: unreadable (...)"
        rest = str(exc).removeprefix(f"{path}: ").replace(f"{what} ", "", 1)
        raise error(f"{where}: {'file ' + rest if rest.startswith('of ') else rest}") from None
    try:
        with zipfile.ZipFile(path) as zf:
            infos = _members(zf, where, members, error)
            return {name: _read_member(zf, info, name, members[name], where, error) for name, info in infos.items()}
    except SkyharvestError:
        raise
    except zipfile.BadZipFile as exc:
        if "not a zip file" in str(exc).lower():
            raise error(f"{where}: not an npz archive (not a zip file, or a truncated one)") from None
        raise error(f"{where}: unreadable ({_reason(exc)})") from None
    except _DAMAGE as exc:
        raise error(f"{where}: unreadable ({_reason(exc)})") from None


def _reason(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return (text[:120] if text else type(exc).__name__)


def _members(zf: zipfile.ZipFile, where: str, members: dict, error) -> dict[str, zipfile.ZipInfo]:
    infos = zf.infolist()
    if len(infos) > _MAX_MEMBERS:
        raise error(f"{where}: {len(infos)} members, expected {len(members)}")
    names = [info.filename[:-4] if info.filename.endswith(".npy") else info.filename for info in infos]
    for name in members:  # a foreign archive is named by what it lacks
        if name not in names:
            raise error(f"{where}: missing {name!r}")
    found: dict[str, zipfile.ZipInfo] = {}
    for name, info in zip(names, infos):
        if name not in members or not info.filename.endswith(".npy"):
            raise error(f"{where}: unexpected member {info.filename[:60]!r}")
        if name in found:
            raise error(f"{where}: member {name!r} appears twice")
        if info.flag_bits & 0x1:
            raise error(f"{where}: member {name!r} is encrypted")
        found[name] = info
    return {name: found[name] for name in members}


def _read_member(zf: zipfile.ZipFile, info: zipfile.ZipInfo, name: str, want: tuple, where: str, error) -> np.ndarray:
    kinds, dims = want
    with zf.open(info) as fh:
        version = npy_format.read_magic(fh)
        if version == (1, 0):
            shape, fortran, dtype = npy_format.read_array_header_1_0(fh)
        elif version == (2, 0):
            shape, fortran, dtype = npy_format.read_array_header_2_0(fh)
        else:
            raise error(f"{where}: {name}: npy format version {version[0]}.{version[1]} is not supported")
        if dtype.hasobject or dtype.fields is not None or dtype.subdtype is not None or dtype.kind not in _PLAIN_KINDS:
            raise error(f"{where}: {name}: dtype {dtype.str} is not a plain number or string array")
        if kinds is not None and dtype.kind not in kinds:
            expected = " or ".join(_KIND_NAMES[k] for k in kinds)
            raise error(f"{where}: {name}: a {_KIND_NAMES[dtype.kind]} array ({dtype.str}), expected {expected}")
        if isinstance(dims, tuple) and tuple(shape) != dims:
            raise error(f"{where}: {name}: shape {tuple(shape)}, expected {dims}")
        if isinstance(dims, int) and len(shape) != dims:
            raise error(f"{where}: {name}: {len(shape)} dimensions (shape {tuple(shape)[:4]}), expected {dims}")
        count = math.prod(int(s) for s in shape)
        if count > limits.MAX_ARRAY_ELEMENTS:
            raise error(f"{where}: {name}: declares {count} elements, over the limit of {limits.MAX_ARRAY_ELEMENTS}")
        nbytes = count * dtype.itemsize
        if dtype.itemsize == 0 or nbytes > 8 * limits.MAX_ARRAY_ELEMENTS:
            raise error(f"{where}: {name}: {dtype.str} elements of {dtype.itemsize} bytes are not supported")
        if info.file_size != fh.tell() + nbytes:
            raise error(f"{where}: {name}: {info.file_size - fh.tell()} data bytes, its header declares {nbytes}")
        data = fh.read(nbytes)
        if len(data) != nbytes or fh.read(1):
            raise error(f"{where}: {name}: truncated ({len(data)} of {nbytes} data bytes)")
    arr = np.frombuffer(data, dtype=dtype, count=count).reshape(shape, order="F" if fortran else "C")
    return np.array(arr, order="C")
