"""The one output rule of every file this package writes, the checked ``.npz`` opener and the text opener.

:func:`atomic_write` is used by every writer (missions, UI datasets, maps, point clouds,
localization results, figures, reports, the raster cache). It

- writes to a temporary file in the target's own folder, ``fsync``\\ s it, then ``os.replace``\\ s
  it over the target and ``fsync``\\ s the folder: a reader (or a crash, SIGKILL included) sees
  either the old file or the complete new one, never a mix;
- removes the temporary file on ANY failure, ``KeyboardInterrupt`` and ``SystemExit`` included;
- refuses, before writing anything, a target that resolves to one of the command's inputs, a
  target that exists and is not a regular file (a folder, a device such as ``/dev/full``, a fifo,
  a socket), an existing target without ``force`` (the message says to pass ``--force``), and a
  target whose folder is missing (the message names it: "create it first").

A symbolic link as target is followed: the file it points to is replaced, the link is kept.

:func:`open_text` / :func:`read_text` open every text input (terrain tables, point clouds), plain
or compressed (``.gz``, ``.bz2``, ``.xz``, single-member ``.zip``), with one clear error for a
damaged archive.

This module is the bottom layer: it imports no first-party module.
"""

from __future__ import annotations

import argparse
import bz2
import contextlib
import gzip
import io
import lzma
import os
import stat
import tempfile
import zipfile
import zlib
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np

__all__ = [
    "PathLike", "check_output", "atomic_write", "write_bytes", "write_text", "open_npz", "load_npy", "ensure_output_dir",
    "add_force_argument", "COMPRESSIONS", "split_compression", "open_text", "read_text",
]

PathLike = str | os.PathLike[str]

# New files get the usual 0o666 & ~umask, not mkstemp's private 0o600 (read once: os.umask can only
# be read by setting it, which is not thread-safe later on).
_UMASK = os.umask(0o022)
os.umask(_UMASK)

_KINDS = (
    (stat.S_ISDIR, "a directory"), (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
    (stat.S_ISFIFO, "a fifo (named pipe)"), (stat.S_ISSOCK, "a socket"),
)


def _kind(mode: int) -> str:
    """What a non-regular file is, in words."""
    return next((name for test, name in _KINDS if test(mode)), "not a regular file")


def _same_as_input(target: str, inputs: Iterable[PathLike | None]) -> str | None:
    """The input ``target`` resolves to (realpath or the same inode), else None."""
    real = os.path.realpath(target)
    for inp in inputs:
        if inp is None:
            continue
        p = os.fspath(inp)
        if not os.path.exists(p):  # a name (a terrain generator, say), not a file that could be destroyed
            continue
        if os.path.realpath(p) == real:
            return p
        with contextlib.suppress(OSError):
            if os.path.samefile(p, target):
                return p
    return None


def check_output(path: PathLike, *, inputs: Iterable[PathLike | None] = (), force: bool = False,
                 what: str = "output", flag: str = "--out") -> Path:
    """Check the output rule for ``path`` without writing; returns the real target path.

    Args:
        path: the output file.
        inputs: the files the command reads (None entries are ignored); the output may be none of them.
        force: allow replacing an existing regular file.
        what: what the file is, for messages ("mission", "map file").
        flag: the option that names the output, for messages.

    Raises:
        ValueError: ``path`` names a folder, is an input, or exists and is not a regular file.
        FileExistsError: ``path`` exists and ``force`` is False.
        FileNotFoundError: the folder of ``path`` does not exist.
    """
    raw = os.fspath(path)
    if not raw or raw.endswith((os.sep, "/")) or os.path.basename(raw) in ("", ".", ".."):
        raise ValueError(f"{flag} {raw!r} names a folder; {flag} must name the {what} file to write")
    target = os.path.realpath(raw)  # a symlink is followed: its file is replaced, the link kept
    same = _same_as_input(raw, inputs)
    if same is not None:
        raise ValueError(f"{flag} {raw!r} is the input file {same!r}; writing it would destroy the input: "
                         f"choose another {flag}")
    parent = os.path.dirname(target)
    if not os.path.isdir(parent):
        raise FileNotFoundError(f"folder {os.path.dirname(os.path.abspath(raw))!r} of {what} {raw!r} does not exist; "
                                "create it first")
    try:
        st = os.stat(target)
    except FileNotFoundError:
        return Path(target)
    if not stat.S_ISREG(st.st_mode):
        raise ValueError(f"{flag} {raw!r} is {_kind(st.st_mode)}, not a regular file; {flag} must name a "
                         f"{what} file to write")
    if not force:
        raise FileExistsError(f"{what} {raw!r} already exists; pass --force to replace it")
    return Path(target)


def add_force_argument(parser: argparse.ArgumentParser) -> None:
    """The ``--force`` flag of every command that writes one output file (same wording everywhere)."""
    parser.add_argument("--force", action="store_true",
                        help="replace the output file if it exists (never an input file, a folder or a device)")


def _fsync_dir(folder: str) -> None:
    """Make a rename in ``folder`` durable where the OS allows it (not on Windows)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _publish(tmp: str, target: str, force: bool) -> None:
    """Move the finished ``tmp`` to ``target``: no-clobber (a hard link) unless ``force``."""
    if not force:
        try:
            os.link(tmp, target)  # atomic and fails if the target appeared since the check
        except FileExistsError:
            raise FileExistsError(f"{target!r} appeared while it was being written; pass --force to replace it") from None
        except OSError:  # no hard links on this file system: fall back to the (checked) rename
            os.replace(tmp, target)
        else:
            os.unlink(tmp)
        return
    os.replace(tmp, target)


@contextlib.contextmanager
def _staged(path: PathLike, inputs: Iterable[PathLike | None], force: bool, what: str,
            flag: str) -> Iterator[tuple[str, str]]:
    """The one temp-file-then-publish sequence behind both writers: yields ``(temp path, target)``.

    The output rule is checked first; the temp file lies in the target's folder; after the block it
    is fsync'ed, given the umask's mode and published (:func:`_publish`); on ANY failure it is removed.
    """
    inputs = tuple(inputs)
    target = os.fspath(check_output(path, inputs=inputs, force=force, what=what, flag=flag))
    folder, name = os.path.split(target)
    try:
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{name}.", suffix=".tmp")
    except OSError as exc:
        raise OSError(f"cannot write {what} {os.fspath(path)!r}: {exc.strerror or exc}") from None
    os.close(fd)
    try:
        yield tmp, target
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_UMASK)
        _publish(tmp, target, force)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError) and not isinstance(exc, FileExistsError):
            raise OSError(f"writing {what} {os.fspath(path)!r} failed: {exc.strerror or exc}") from None
        raise
    _fsync_dir(folder)


def atomic_write(path: PathLike, write: Callable[[IO[bytes]], Any], *, inputs: Iterable[PathLike | None] = (),
                 force: bool = False, what: str = "output", flag: str = "--out") -> Path:
    """Write ``path`` atomically through ``write(binary_file)`` under the output rule (module docstring).

    ``write`` gets an open binary file in the target folder; it must not close it. Returns the
    path written (a symlink's target). Raises what :func:`check_output` raises, and ``OSError``
    naming ``path`` when the folder is not writable or the disk is full; an older file at
    ``path`` is left untouched by every failure.
    """
    with _staged(path, inputs, force, what, flag) as (tmp, target):
        with open(tmp, "wb") as f:
            write(f)
    return Path(target)


def write_bytes(path: PathLike, data: bytes, **kwargs: Any) -> Path:
    """:func:`atomic_write` of ``data``; keyword arguments as there."""
    return atomic_write(path, lambda f: f.write(data), **kwargs)


def write_text(path: PathLike, text: str, **kwargs: Any) -> Path:
    """:func:`atomic_write` of ``text`` as UTF-8; keyword arguments as there."""
    return write_bytes(path, text.encode("utf-8"), **kwargs)


def ensure_output_dir(path: PathLike, *, what: str = "output folder", flag: str = "--out") -> Path:
    """Create the output folder ``path`` if needed (its parent must exist, the same rule as for files).

    The experiment commands write several files into such a folder and replace their own
    earlier files there (each one atomically).

    Raises:
        ValueError: ``path`` exists and is not a folder.
        FileNotFoundError: the parent folder does not exist.
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValueError(f"{flag} {os.fspath(path)!r} exists and is not a folder; {flag} must name the {what}")
    parent = p.resolve().parent
    if not p.exists() and not parent.is_dir():
        raise FileNotFoundError(f"folder {str(parent)!r} of {what} {os.fspath(path)!r} does not exist; create it first")
    p.mkdir(exist_ok=True)
    return p


# What numpy, zipfile and zlib raise for a damaged archive or member (a ValueError only when it is
# numpy's refusal of a pickled member: other ValueErrors inside the block are the caller's own).
_DAMAGED = (zipfile.BadZipFile, EOFError, zlib.error)


def _damaged(what: str, p: str, exc: BaseException, tail: str) -> ValueError:
    """The one-line error for a damaged ``.npz``."""
    msg = str(exc).splitlines()[0] if str(exc) else ""
    if "allow_pickle" in msg:  # say what the member is, not how to load pickles
        msg = "a member holds pickled Python objects, which are never loaded"
    return ValueError(f"{what} {p!r} is corrupted or truncated ({type(exc).__name__}: {msg}){tail}")


@contextlib.contextmanager
def open_npz(path: PathLike, *, what: str = "file", hint: str = "") -> Iterator[Any]:
    """``numpy.load`` of a ``.npz`` (never unpickling) as a context manager, with one clear error.

    A missing file raises ``FileNotFoundError``; a file that is not a zip archive (a text file
    named ``.npz``, a plain ``.npy``, random bytes), a truncated or damaged one raise a
    ``ValueError`` naming the file and saying which, followed by ``hint``. Damaged members read
    inside the ``with`` block are reported the same way; the block's own errors pass unchanged.
    """
    p = os.fspath(path)
    tail = f"; {hint}" if hint else ""
    if not os.path.isfile(p):
        raise FileNotFoundError(f"{what} {p!r} does not exist{tail}")
    if not zipfile.is_zipfile(p):
        with open(p, "rb") as fh:
            head = fh.read(6)
        kind = "a plain .npy array" if head == b"\x93NUMPY" else "not an .npz (zip) archive"
        raise ValueError(f"{what} {p!r} is {kind}: corrupted, truncated or another format{tail}")
    with open(p, "rb") as fh:  # our own handle: np.load leaks its own when a damaged zip fails to open
        try:
            z = np.load(fh, allow_pickle=False)
        except (*_DAMAGED, OSError, ValueError) as exc:
            raise _damaged(what, p, exc, tail) from None
        with z:
            try:
                yield z
            except _DAMAGED as exc:
                raise _damaged(what, p, exc, tail) from None
            except ValueError as exc:
                if "allow_pickle" in str(exc):
                    raise _damaged(what, p, exc, tail) from None
                raise


def load_npy(path: PathLike, *, what: str = "file", hint: str = "") -> np.ndarray[Any, Any]:
    """A plain ``.npy`` array (never unpickled); one clear ``ValueError`` for anything else.

    A file that does not start with the ``.npy`` magic (a text file, a zip archive, random
    bytes), a truncated one and one that holds pickled objects are each named as such,
    followed by ``hint``; a missing file raises ``FileNotFoundError``.
    """
    p = os.fspath(path)
    tail = f"; {hint}" if hint else ""
    if not os.path.isfile(p):
        raise FileNotFoundError(f"{what} {p!r} does not exist{tail}")
    with open(p, "rb") as fh:
        magic = fh.read(6)
    if magic != b"\x93NUMPY":
        kind = "an .npz (zip) archive, not a .npy array" if zipfile.is_zipfile(p) else (
            "not a .npy array: corrupted, truncated or another format")
        raise ValueError(f"{what} {p!r} is {kind}{tail}")
    try:
        return np.asarray(np.load(p, allow_pickle=False))
    except (ValueError, OSError, EOFError) as exc:
        text = str(exc).splitlines()[0] if str(exc) else ""
        why = ("it holds pickled Python objects, which are never loaded" if "allow_pickle" in text
               else f"corrupted or truncated ({type(exc).__name__}: {text})")
        raise ValueError(f"{what} {p!r} is not a readable .npy array: {why}{tail}") from None


# ---------------------------------------------------------------------------- compressed text
#: The compressions a text reader accepts around its own extension (``soundings.csv.xz``).
COMPRESSIONS: tuple[str, ...] = (".gz", ".bz2", ".xz", ".zip")
# What the standard-library decompressors raise for a damaged or truncated stream (gzip's
# BadGzipFile and bz2's "Invalid data stream" are OSErrors).
_DAMAGED_STREAM = (OSError, EOFError, lzma.LZMAError, zlib.error, zipfile.BadZipFile)


def split_compression(path: PathLike) -> tuple[str, str | None]:
    """``(inner extension, compression)`` of ``path``, both lower case with the dot.

    ``"a/soundings.CSV.xz"`` -> ``(".csv", ".xz")``; ``"grid.xyz"`` -> ``(".xyz", None)``.
    """
    name = os.path.basename(os.fspath(path)).lower()
    stem, ext = os.path.splitext(name)
    if ext in COMPRESSIONS:
        return os.path.splitext(stem)[1], ext
    return ext, None


def _zip_member(p: str, zf: zipfile.ZipFile, what: str) -> IO[bytes]:
    members = [i for i in zf.infolist() if not i.is_dir()]
    if len(members) != 1:
        names = [i.filename for i in members][:5]
        raise ValueError(f"{what} {p!r} is a .zip with {len(members)} files {names}; it must hold exactly one text file")
    return zf.open(members[0])


@contextlib.contextmanager
def open_text(path: PathLike, *, what: str = "file") -> Iterator[IO[str]]:
    """Open a text file for reading (UTF-8, undecodable bytes replaced), decompressing by extension.

    ``.gz``, ``.bz2``, ``.xz`` and ``.zip`` (a single member) are read with the standard library
    (:data:`COMPRESSIONS`). A missing file raises ``FileNotFoundError``; a damaged or truncated
    archive, also when found while the ``with`` block reads it, one ``ValueError`` naming the file.
    """
    p = os.fspath(path)
    if not os.path.isfile(p):
        raise FileNotFoundError(f"{what} {p!r} does not exist")
    comp = split_compression(p)[1]
    if comp is None:
        with open(p, encoding="utf-8", errors="replace") as fh:
            yield fh
        return
    with contextlib.ExitStack() as stack:
        try:
            raw: IO[bytes]
            if comp == ".gz":
                raw = stack.enter_context(gzip.open(p, "rb"))  # type: ignore[arg-type]
            elif comp == ".bz2":
                raw = stack.enter_context(bz2.open(p, "rb"))
            elif comp == ".xz":
                raw = stack.enter_context(lzma.open(p, "rb"))
            else:
                zf = stack.enter_context(zipfile.ZipFile(p))
                raw = stack.enter_context(_zip_member(p, zf, what))
            text = stack.enter_context(io.TextIOWrapper(raw, encoding="utf-8", errors="replace"))
        except _DAMAGED_STREAM as exc:
            raise _damaged_stream(what, p, comp, exc) from None
        try:
            yield text
        except _DAMAGED_STREAM as exc:
            raise _damaged_stream(what, p, comp, exc) from None


def _damaged_stream(what: str, p: str, comp: str, exc: BaseException) -> ValueError:
    msg = str(exc).splitlines()[0] if str(exc) else ""
    return ValueError(f"{what} {p!r} is not a readable {comp} archive: corrupted or truncated "
                      f"({type(exc).__name__}: {msg})")


def read_text(path: PathLike, *, what: str = "file") -> str:
    """The whole text of ``path`` through :func:`open_text` (compressed or not)."""
    with open_text(path, what=what) as fh:
        return fh.read()


@contextlib.contextmanager
def atomic_write_path(path: PathLike, *, inputs: Iterable[PathLike | None] = (), force: bool = False,
                      what: str = "output", flag: str = "--out") -> Iterator[str]:
    """:func:`atomic_write` for writers that open files by name (rasterio, netCDF4): yields a temp *path*.

    The temporary file is in the target's folder (same name pattern as :func:`atomic_write`); the
    ``with`` block writes it by name and closes it; on a clean exit it is ``fsync``\\ ed and moved
    over ``path`` (no-clobber unless ``force``), on ANY failure it is removed and an older file at
    ``path`` is left untouched. The output rule is checked before the block runs.
    """
    with _staged(path, inputs, force, what, flag) as (tmp, _target):
        yield tmp
