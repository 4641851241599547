"""auvgp_env.limits: memory guard, size parser, count check and the checked array conversion."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from auvgp_env import limits
from auvgp_env.limits import (
    DEFAULT_MAX_MEMORY_BYTES,
    ResourceLimitError,
    check_count,
    check_memory,
    format_bytes,
    max_memory_bytes,
    parse_size,
    real_array,
)


@pytest.mark.parametrize(
    ("text", "expected"),
    [("8G", 8 * 1024**3), ("512M", 512 * 1024**2), ("1.5GiB", int(1.5 * 1024**3)), ("1e9", 10**9),
     ("4096", 4096), (2048, 2048), ("16k", 16 * 1024), (" 2 T ", 2 * 1024**4), ("3gb", 3 * 1024**3)],
)
def test_parse_size(text: str | int, expected: int) -> None:
    assert parse_size(text) == expected


@pytest.mark.parametrize("bad", ["", "abc", "-1G", "0", "nan", "inf", "1e400", "8X", True, None, [1]])
def test_parse_size_refuses_with_the_flag_name(bad: object) -> None:
    with pytest.raises(ValueError, match="--max-memory"):
        parse_size(bad)  # type: ignore[arg-type]


def test_default_is_half_the_physical_ram() -> None:
    import os

    ram = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    assert DEFAULT_MAX_MEMORY_BYTES == ram // 2


def test_limit_precedence(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(limits.ENV_VAR, raising=False)
    assert max_memory_bytes() == DEFAULT_MAX_MEMORY_BYTES
    monkeypatch.setenv(limits.ENV_VAR, "1G")
    assert max_memory_bytes() == 1024**3
    assert max_memory_bytes("2G") == 2 * 1024**3  # the per-call value wins over the environment
    monkeypatch.setenv(limits.ENV_VAR, "lots")
    with pytest.raises(ValueError, match=r"\$AUVGP_MAX_MEMORY"):
        max_memory_bytes()


def test_check_memory_names_size_limit_and_override() -> None:
    """issue 16 defect 6: a refusal names the size, the limit and how to raise it."""
    assert check_memory(1024, "a thing", limit="1M") == 1024**2
    with pytest.raises(ResourceLimitError) as info:
        check_memory(3 * 1024**3, "simulating 1e9 m", limit="1G", flag="--max-memory")
    msg = str(info.value)
    assert "3.0 GiB" in msg and "1.0 GiB" in msg and "--max-memory 4G" in msg and "AUVGP_MAX_MEMORY" in msg
    assert "\n" not in msg
    assert isinstance(info.value, ValueError)  # the CLI prints ValueErrors as one line, exit 2
    with pytest.raises(ResourceLimitError, match=r"--max-memory 20T"):
        check_memory(16 * 1024**4, "a huge mission", limit="1G")
    with pytest.raises(ResourceLimitError, match='max_memory="16G"'):
        check_memory(float("inf"), "n_particles=1e300", limit="1G", flag="max_memory")


def test_format_bytes() -> None:
    assert format_bytes(512) == "512 B"
    assert format_bytes(3 * 1024**3) == "3.0 GiB"
    assert format_bytes(5 * 1024**5) == "5120.0 TiB"


@pytest.mark.parametrize(("value", "expected"), [(3, 3), (1e3, 1000), (np.int64(7), 7), (np.float32(2.0), 2)])
def test_check_count_accepts_whole_numbers(value: object, expected: int) -> None:
    assert check_count(value, "--beams") == expected  # type: ignore[arg-type]


@pytest.mark.parametrize("bad", [0, -1, 1.5, float("nan"), float("inf"), "3", True, None, 1 + 0j])
def test_check_count_refuses(bad: object) -> None:
    with pytest.raises(ValueError, match="--beams"):
        check_count(bad, "--beams")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="<= 10"):
        check_count(11, "n", maximum=10)


def test_real_array_refuses_complex_instead_of_truncating() -> None:
    """issue 16 defect 8: complex input was truncated with only a ComplexWarning."""
    with pytest.raises(ValueError, match="complex"):
        real_array(np.array([1 + 2j, 3 + 0j]), "poses")


def test_real_array_names_first_bad_row_and_shape() -> None:
    a = np.zeros((5, 6))
    a[3, 2] = np.inf
    with pytest.raises(ValueError, match=r"poses_dr must be finite, but row 3 is"):
        real_array(a, "poses_dr", (None, 6))
    with pytest.raises(ValueError, match=r"shape \(N, 3\), got \(5, 6\)"):
        real_array(a, "cloud", (None, 3))
    with pytest.raises(ValueError, match=r"numeric array"):
        real_array(np.array(["a", "b"]), "cloud")
    with pytest.raises(ValueError, match=r"numeric array"):
        real_array([[1, 2], [3]], "cloud")
    out = real_array([[1, 2, 3]], "cloud", (None, 3))
    assert out.dtype == np.float64 and out.shape == (1, 3)
    assert np.isnan(real_array([np.nan], "z", finite=False)[0])
    with pytest.raises(ValueError, match="the value"):
        real_array(np.float64("nan"), "scalar", ())


_dtypes = st.sampled_from([np.float64, np.float32, np.int64, np.complex128, np.bool_, np.uint8])


@settings(max_examples=150, deadline=None)
@given(hnp.arrays(_dtypes, hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=5)),  # NaN/inf included
       st.sampled_from([None, (None, 3), (None,), (2, 2)]))
def test_real_array_never_raises_anything_but_valueerror(arr: np.ndarray, shape: tuple | None) -> None:
    """Property: any array (NaN, inf, complex, wrong shape, bool) -> a float64 result or a ValueError."""
    try:
        out = real_array(arr, "x", shape)
    except ValueError:
        return
    assert out.dtype == np.float64 and np.all(np.isfinite(out))
    assert not np.iscomplexobj(arr)
    if shape is not None:
        assert out.ndim == len(shape)
