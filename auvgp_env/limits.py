"""Resource and input limits: memory guards and the checked conversion of input arrays.

Resource guards estimate the memory a request needs *before* allocating it.

A careless ``--particles 1e7`` or ``--length 1e9`` used to grow until the machine
swapped. Every large allocation in the package first calls :func:`check_memory`
with its estimate; above the limit it raises :class:`ResourceLimitError` (a
``ValueError``, so the CLI prints one line and exits 2) naming the size, the limit
and how to raise it.

The limit, in order of precedence: the per-call ``limit`` (the ``--max-memory``
flag, the ``max_memory`` kwarg), the environment variable ``AUVGP_MAX_MEMORY``,
then :data:`DEFAULT_MAX_MEMORY_BYTES` (half the physical RAM).

:func:`real_array` is the one conversion of user arrays at a boundary (missions, point
clouds, actions): real dtype, exact shape, finite values, one-line errors.

This module is the bottom layer: it imports nothing first-party.
"""

from __future__ import annotations

import math
import numbers
import os
import re
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "DEFAULT_MAX_MEMORY_BYTES",
    "ENV_VAR",
    "FLOAT64_BYTES",
    "ResourceLimitError",
    "check_count",
    "check_memory",
    "format_bytes",
    "max_memory_bytes",
    "parse_size",
    "real_array",
]

ENV_VAR = "AUVGP_MAX_MEMORY"
FLOAT64_BYTES = 8
# Used when os.sysconf cannot tell the physical RAM (non-POSIX): 8 GiB.
_FALLBACK_RAM_BYTES = 8 * 1024**3

_UNITS = {"": 1, "B": 1, "K": 1024, "M": 1024**2, "G": 1024**3, "T": 1024**4}
_SIZE_RE = re.compile(r"^\s*([0-9]*\.?[0-9]+(?:[eE][+-]?[0-9]+)?)\s*([KMGT]?)(?:I?B)?\s*$", re.IGNORECASE)


class ResourceLimitError(ValueError):
    """A request would need more memory than the configured limit."""


def _physical_ram_bytes() -> int:
    """The machine's physical RAM in bytes (a fixed 8 GiB where it cannot be read)."""
    try:
        pages = os.sysconf("SC_PHYS_PAGES")
        page_size = os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, ValueError, OSError):
        return _FALLBACK_RAM_BYTES
    if pages <= 0 or page_size <= 0:
        return _FALLBACK_RAM_BYTES
    return int(pages) * int(page_size)


DEFAULT_MAX_MEMORY_BYTES: int = _physical_ram_bytes() // 2


def parse_size(text: str | int | float, what: str = "--max-memory") -> int:
    """Parse a size such as ``"8G"``, ``"512M"``, ``"1.5GiB"``, ``"1e9"`` or ``4096`` to bytes.

    Units are binary (K = 1024). Raises ``ValueError`` naming ``what`` for anything
    that is not a positive finite size.
    """
    if isinstance(text, bool):
        raise ValueError(f"{what} must be a size such as 8G or 512M, got {text!r}")
    if isinstance(text, (int, float)):
        value, unit = float(text), ""
    elif isinstance(text, str):
        match = _SIZE_RE.match(text)
        if match is None:
            raise ValueError(f"{what} must be a size such as 8G, 512M or 1e9 (bytes), got {text!r}")
        value, unit = float(match.group(1)), match.group(2).upper()
    else:
        raise ValueError(f"{what} must be a size such as 8G or 512M, got {type(text).__name__}")
    nbytes = value * _UNITS[unit]
    if not math.isfinite(nbytes) or nbytes < 1:
        raise ValueError(f"{what} must be a positive size such as 8G or 512M, got {text!r}")
    return int(nbytes)


def max_memory_bytes(limit: int | str | None = None) -> int:
    """The memory limit in bytes: ``limit`` if given, else ``$AUVGP_MAX_MEMORY``, else the default."""
    if limit is not None:
        return parse_size(limit)
    env = os.environ.get(ENV_VAR)
    if env:
        return parse_size(env, what=f"${ENV_VAR}")
    return DEFAULT_MAX_MEMORY_BYTES


def format_bytes(nbytes: float) -> str:
    """A human size: ``format_bytes(3 * 1024**3) == "3.0 GiB"``."""
    if not math.isfinite(nbytes):
        return str(nbytes)
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if abs(nbytes) < 1024 or unit == "TiB":
            return f"{nbytes:.0f} {unit}" if unit == "B" else f"{nbytes:.1f} {unit}"
        nbytes /= 1024
    return f"{nbytes:.1f} PiB"  # pragma: no cover - loop always returns


def check_memory(nbytes: float, what: str, limit: int | str | None = None, flag: str = "--max-memory") -> int:
    """Refuse ``what`` if it needs ``nbytes`` (estimated) above the memory limit.

    ``flag`` is how the caller can raise the limit (a CLI flag or a kwarg name);
    the message also names ``$AUVGP_MAX_MEMORY``. Returns the limit used (bytes).
    """
    cap = max_memory_bytes(limit)
    if not math.isfinite(nbytes) or nbytes > cap:
        # a CLI flag takes "--max-memory 8G", a keyword max_memory="8G"
        example = f"{flag} {_suggest(nbytes)}" if flag.startswith("-") else f'{flag}="{_suggest(nbytes)}"'
        raise ResourceLimitError(
            f"{what} needs about {format_bytes(nbytes)}, above the memory limit of {format_bytes(cap)}; "
            f"reduce it, or raise the limit with {flag} (e.g. {example}) or ${ENV_VAR}"
        )
    return cap


def check_count(value: float, name: str, minimum: int = 1, maximum: float | None = None) -> int:
    """``value`` as an ``int`` if it is a whole number in ``[minimum, maximum]``, else ``ValueError``.

    ``name`` is what the user typed (a flag or kwarg). Floats such as ``1e3`` are
    accepted when integral, because argparse users write them.
    """
    if isinstance(value, (bool, str, bytes)) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a whole number >= {minimum}, got {value!r}")
    as_float = float(value)
    if not math.isfinite(as_float) or as_float != math.floor(as_float):
        raise ValueError(f"{name} must be a whole number >= {minimum}, got {value!r}")
    if as_float < minimum or (maximum is not None and as_float > maximum):
        upper = "" if maximum is None else f" and <= {maximum:g}"
        raise ValueError(f"{name} must be >= {minimum}{upper}, got {value!r}")
    return int(as_float)


def _suggest(nbytes: float) -> str:
    """A round ``--max-memory`` value just above ``nbytes``."""
    if not math.isfinite(nbytes):
        return "16G"
    want = nbytes * 1.25
    if want >= 1024**4:
        return f"{math.ceil(want / 1024**4)}T"
    return f"{max(1, math.ceil(want / 1024**3))}G"


# ------------------------------------------------------------------ input arrays
def real_array(
    value: object,
    name: str,
    shape: tuple[int | None, ...] | None = None,
    *,
    finite: bool = True,
    dtype: type = np.float64,
    hint: str = "",
) -> NDArray[Any]:
    """``value`` as a real ``dtype`` array, or a one-line ``ValueError`` naming ``name``.

    Refuses complex input (numpy would drop the imaginary part with only a warning),
    object/string arrays, a shape that differs from ``shape`` (``None`` = any size on
    that axis) and, with ``finite``, NaN/inf (the message gives the first bad row).
    ``hint`` is appended to every message (e.g. the flag or function that fixes it).
    """
    tail = f"; {hint}" if hint else ""
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError) as exc:  # ragged nested lists
        raise ValueError(f"{name} must be a numeric array, got {type(value).__name__} ({exc}){tail}") from None
    if np.iscomplexobj(raw):
        raise ValueError(f"{name} must be real numbers, got complex dtype {raw.dtype}{tail}")
    if raw.dtype.kind not in "biuf":
        raise ValueError(f"{name} must be a numeric array, got dtype {raw.dtype}{tail}")
    if shape is not None:
        ok = raw.ndim == len(shape) and all(w is None or w == s for w, s in zip(shape, raw.shape))
        if not ok:
            want = "(" + ", ".join("N" if w is None else str(w) for w in shape) + ("," if len(shape) == 1 else "") + ")"
            raise ValueError(f"{name} must have shape {want}, got {raw.shape}{tail}")
    arr: NDArray[Any] = raw.astype(dtype, copy=False)
    if finite and arr.dtype.kind == "f" and arr.size and not np.isfinite(arr).all():
        bad = np.argwhere(~np.isfinite(arr))[0]
        where = f"row {int(bad[0])}" if arr.ndim >= 1 else "the value"
        first = arr[tuple(bad[:1])] if arr.ndim >= 1 else arr
        raise ValueError(f"{name} must be finite, but {where} is {np.asarray(first).tolist()}{tail}")
    return arr
