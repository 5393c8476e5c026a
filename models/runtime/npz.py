"""Untrusted `.npz` weight files (the switcher, the novelty statistics), read without torch and without pickle.

`read_npz` checks every member of the zip before numpy allocates it — a bounded count and uncompressed
size, a `.npy` header of a numeric dtype whose shape fits in the member's bytes — then returns the arrays.
Any damage is one `ModelLoadError` line naming the file. Text travels as a `meta_json` member: UTF-8 JSON
bytes stored as uint8.
"""

from __future__ import annotations

import json
import math
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from app.core.files import excerpt
from models.runtime.version import ModelLoadError

MAX_NPZ_MEMBERS = 64  # the shipped switcher has 9 arrays, the novelty file 4
MAX_ARRAY_ELEMENTS = 1 << 20  # per array: a 1024×1024 layer is far beyond any of these files
MAX_META_BYTES = 1 << 20  # the JSON metadata (meta_json)
META = "meta_json"
# What a damaged archive raises: zipfile's BadZipFile, OSError and EOFError for a truncated one, a
# RuntimeError subclass for a member compressed by a method zipfile lacks, ValueError from numpy's headers.
_DAMAGE = (OSError, ValueError, TypeError, KeyError, EOFError, RuntimeError, MemoryError, zipfile.BadZipFile)


def _check_members(path: Path, what: str) -> None:
    def refuse(name: str, why: str) -> ModelLoadError:
        return ModelLoadError(f"{path}: corrupt or not a {what} (array {excerpt(name)} {why})")

    with zipfile.ZipFile(path) as zf:
        infos = zf.infolist()
        if len(infos) > MAX_NPZ_MEMBERS:
            raise ModelLoadError(f"{path}: corrupt or not a {what} ({len(infos)} members, at most "
                                 f"{MAX_NPZ_MEMBERS})")
        for info in infos:
            name = info.filename.removesuffix(".npy")
            limit = MAX_META_BYTES if name == META else MAX_ARRAY_ELEMENTS * 8
            if info.file_size > limit + 4096:  # the data and a .npy header
                raise refuse(name, f"is {info.file_size} bytes, more than {limit + 4096}")
            with zf.open(info) as fh:
                version = np.lib.format.read_magic(fh)
                if version == (1, 0):
                    shape, _, dtype = np.lib.format.read_array_header_1_0(fh)
                elif version in ((2, 0), (3, 0)):
                    shape, _, dtype = np.lib.format.read_array_header_2_0(fh)
                else:
                    raise refuse(name, f"has .npy format version {version}")
                header_bytes = fh.tell()
            if dtype.hasobject or dtype.kind not in "biuf":
                raise refuse(name, f"has dtype {excerpt(str(dtype))}, not a number type")
            count = math.prod(int(n) for n in shape)
            if count > (MAX_META_BYTES if name == META else MAX_ARRAY_ELEMENTS):
                raise refuse(name, f"claims shape {excerpt(tuple(shape))}: too large for a {what}")
            if count * dtype.itemsize > info.file_size - header_bytes:
                raise refuse(name, f"claims shape {excerpt(tuple(shape))}, more than its "
                                   f"{info.file_size - header_bytes} bytes hold")


def read_npz(path: str | Path, what: str) -> tuple[dict[str, NDArray[Any]], Any]:
    """(the arrays but `meta_json`, the decoded `meta_json` or None); ModelLoadError naming `what` otherwise."""
    p = Path(path)
    try:
        _check_members(p, what)
        with np.load(p, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files if k != META}
            meta = json.loads(bytes(z[META]).decode()) if META in z.files else None
    except ModelLoadError:
        raise
    except _DAMAGE as exc:
        raise ModelLoadError(f"{p}: corrupt or not a {what} ({type(exc).__name__})") from None
    return arrays, meta


def meta_member(meta: dict[str, Any]) -> NDArray[np.uint8]:
    """`meta` as the uint8 `meta_json` member `read_npz` decodes."""
    return np.frombuffer(json.dumps(meta, default=str).encode(), np.uint8)
