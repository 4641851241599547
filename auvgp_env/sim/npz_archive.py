"""One-file ``.npz`` archives with a JSON header: the on-disk form of missions and UI datasets.

An archive is an uncompressed ``numpy.savez`` file holding named arrays plus one string member
(the *header key*) with a JSON object that carries ``schema_version`` and whatever the format
needs. ``read_archive`` turns every way such a file can be wrong (missing, not a zip, a plain
``.npy``, another npz, another schema version, missing members, a damaged member) into one
``FileNotFoundError`` or ``ValueError`` that names the file, the problem and the fix; nothing
leaks from inside numpy or zipfile. ``auvgp_env.sim.mission`` and ``auvgp_env.uncertainty.inputs`` use it;
:func:`jsonable` makes their headers' metadata JSON-safe.
"""

from __future__ import annotations

import json
import os
import zipfile
import zlib
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from auvgp_env.fileio import PathLike, atomic_write

__all__ = ["write_archive", "read_archive", "jsonable"]

_NPY_MAGIC = b"\x93NUMPY"


def jsonable(obj: Any) -> Any:
    """``obj`` with numpy scalars/arrays and tuples (inside dicts and lists) turned into plain JSON types."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


class _FormatError(ValueError):
    """A problem already described for the user (re-raised as is)."""


def write_archive(path: str | os.PathLike, header: Mapping[str, Any], arrays: Mapping[str, NDArray[Any]],
                  header_key: str, *, force: bool = True, inputs: Iterable[PathLike | None] = (),
                  what: str = "archive") -> Path:
    """Write ``arrays`` and the JSON ``header`` to ONE uncompressed ``.npz`` at exactly ``path``, atomically.

    The output rule of ``auvgp_env.fileio.atomic_write``: never one of ``inputs``, never a
    special file, an existing file only with ``force`` (the Python API's default; the CLI
    passes its ``--force``), and the folder must exist. Returns the path written.
    """
    members: dict[str, Any] = {**arrays, header_key: np.array(json.dumps(header))}
    # A file object: numpy would otherwise append ".npz" to the name.
    return atomic_write(path, lambda f: np.savez(f, **members), force=force, inputs=inputs, what=what)


def read_archive(
    path: str | os.PathLike,
    *,
    what: str,
    header_key: str,
    schema_version: int,
    required: Callable[[dict[str, Any]], Sequence[str]],
    make_hint: str,
    regen_hint: str,
) -> tuple[dict[str, Any], dict[str, NDArray[Any]]]:
    """Read an archive written by ``write_archive`` → ``(header, arrays)``.

    Args:
        path: the file.
        what: what the file holds, for messages ("mission", "UI dataset").
        header_key: name of the JSON header member.
        schema_version: the only version this code reads.
        required: header → names of the arrays that must be present (all are returned).
        make_hint: how to make such a file (for "does not exist" / "not a ..." messages).
        regen_hint: how to get a good file again (for version and damage messages).

    Raises:
        FileNotFoundError: no such file.
        ValueError: every other problem, with the file, the problem and ``regen_hint``.
    """
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"{what} file {path!r} does not exist; {make_hint}")
    if not zipfile.is_zipfile(path):
        with open(path, "rb") as fh:
            if fh.read(len(_NPY_MAGIC)) == _NPY_MAGIC:
                raise ValueError(f"{path!r} is a plain .npy array, not a {what} .npz; {make_hint}")
        raise ValueError(f"{what} file {path!r} is corrupted or truncated, or not a readable .npz (zip) archive at "
                         f"all; {regen_hint}")
    try:
        # Our own file handle: np.load leaks its handle when a damaged zip fails to open.
        with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as z:
            names = set(z.files)
            if header_key not in names:
                raise _FormatError(f"{path!r} is an npz file but not a {what} (no {header_key!r} entry); {make_hint}")
            header = json.loads(str(z[header_key][()]))
            if not isinstance(header, dict):
                raise _FormatError(f"{what} file {path!r} has a malformed {header_key!r} header (not a JSON object); "
                                   f"{regen_hint}")
            version = header.get("schema_version")
            if version != schema_version:
                raise _FormatError(f"{what} file {path!r} has schema version {version!r}, this auvgp-env reads version "
                                   f"{schema_version}; {regen_hint}")
            keys = list(required(header))
            missing = [k for k in keys if k not in names]
            if missing:
                raise _FormatError(f"{what} file {path!r} lacks arrays {missing} (truncated or corrupted); {regen_hint}")
            arrays = {k: z[k] for k in keys}
    except _FormatError:
        raise
    except (ValueError, zipfile.BadZipFile, EOFError, zlib.error, OSError, KeyError, json.JSONDecodeError) as exc:
        msg = str(exc).splitlines()[0] if str(exc) else ""
        if "allow_pickle" in msg:  # an object member: say what it is, not how to unpickle it
            msg = "a member holds pickled Python objects, which are never loaded"
        raise ValueError(f"{what} file {path!r} is corrupted or truncated ({type(exc).__name__}: {msg}); "
                         f"{regen_hint}") from None
    return header, arrays
