"""The shared one-file npz archive format: round trip and every bad-file path with its message."""

import json
import zipfile

import numpy as np
import pytest

from auvgp_env.sim.npz_archive import jsonable, read_archive, write_archive

KW = dict(what="widget", header_key="w_json", schema_version=3, required=lambda h: ["a", "b"] + (["c"] if h.get("c") else []),
          make_hint="make one with make_widget", regen_hint="regenerate it with make_widget")


@pytest.fixture
def good(tmp_path):
    p = tmp_path / "good"  # no suffix: the file must land at exactly this path
    write_archive(p, {"schema_version": 3, "c": True, "note": "x"},
                  {"a": np.arange(5.0), "b": np.eye(2, dtype=np.int8), "c": np.zeros(3)}, "w_json")
    return p


def test_round_trip_at_exact_path_with_conditional_members(good):
    assert good.exists() and not good.with_suffix(".npz").exists()
    header, arrays = read_archive(good, **KW)
    assert header == {"schema_version": 3, "c": True, "note": "x"}
    assert set(arrays) == {"a", "b", "c"}
    np.testing.assert_array_equal(arrays["a"], np.arange(5.0))
    assert arrays["b"].dtype == np.int8


def _rewrite(src, dst, header=None, drop=(), damage=None):
    with np.load(src) as z:
        arrays = {k: z[k] for k in z.files}
    if header is not None:
        arrays["w_json"] = np.array(header if isinstance(header, str) else json.dumps(header))
    for k in drop:
        arrays.pop(k)
    np.savez(dst, **arrays)
    if damage:
        bad = dst.with_name("damaged.npz")
        with zipfile.ZipFile(dst) as zin, zipfile.ZipFile(bad, "w") as zout:
            for item in zin.infolist():
                payload = zin.read(item.filename)
                zout.writestr(item, payload[:60] if item.filename == damage else payload)
        return bad
    return dst


@pytest.mark.parametrize("case,match", [
    ("truncated", "corrupted or truncated"),
    ("junk", "not a readable .npz"),
    ("npy", "plain .npy array, not a widget"),
    ("other_npz", "not a widget .*make_widget"),
    ("version", "schema version 7, this auvgp-env reads version 3; regenerate"),
    ("malformed", "malformed 'w_json' header"),
    ("bad_json", "corrupted or truncated \\(JSONDecodeError"),
    ("missing", r"lacks arrays \['c'\]"),
    ("damaged_member", "corrupted or truncated"),
])
def test_every_bad_file_is_a_value_error_naming_file_problem_and_fix(good, tmp_path, case, match):
    p = tmp_path / f"{case}.npz"
    if case == "truncated":
        p.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    elif case == "junk":
        p.write_bytes(b"not a zip" * 20)
    elif case == "npy":
        p = tmp_path / "a.npy"
        np.save(p, np.arange(3))
    elif case == "other_npz":
        np.savez(p, a=np.arange(3))
    elif case == "version":
        _rewrite(good, p, header={"schema_version": 7})
    elif case == "malformed":
        _rewrite(good, p, header=[1, 2])
    elif case == "bad_json":
        _rewrite(good, p, header="{not json")
    elif case == "missing":
        _rewrite(good, p, drop=["c"])
    elif case == "damaged_member":
        p = _rewrite(good, p, damage="a.npy")
    with pytest.raises(ValueError, match=match) as info:
        read_archive(p, **KW)
    assert str(p) in str(info.value) or repr(str(p)) in str(info.value)


def test_missing_file_is_file_not_found_with_the_hint(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist; make one with make_widget"):
        read_archive(tmp_path / "nope.npz", **KW)


def test_jsonable_converts_numpy_and_tuples():
    out = jsonable({1: (np.float32(0.5), np.arange(2)), "k": [np.int64(3), {"z": np.bool_(True)}], "s": "x"})
    assert out == {"1": [0.5, [0, 1]], "k": [3, {"z": True}], "s": "x"}
    assert json.loads(json.dumps(out)) == out
    assert type(out["k"][0]) is int and type(out["k"][1]["z"]) is bool


def test_write_archive_is_atomic_and_follows_the_output_rule(good, tmp_path, monkeypatch):
    """issue 16 defects 2, 3, 4: an interrupted write keeps the older archive; inputs, special files and
    missing folders are refused; an existing file is replaced only with force."""
    old = good.read_bytes()

    def boom(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(np, "savez", boom)
    with pytest.raises(KeyboardInterrupt):
        write_archive(good, {"schema_version": 3}, {"a": np.zeros(2), "b": np.zeros(2)}, "w_json")
    monkeypatch.undo()
    assert good.read_bytes() == old and not [n for n in tmp_path.iterdir() if n.name.endswith(".tmp")]
    args = ({"schema_version": 3}, {"a": np.zeros(2), "b": np.zeros(2)}, "w_json")
    with pytest.raises(FileExistsError, match="--force"):
        write_archive(good, *args, force=False)
    with pytest.raises(ValueError, match="input file"):
        write_archive(good, *args, inputs=[good])
    with pytest.raises(ValueError, match="directory"):
        write_archive(tmp_path, *args)
    with pytest.raises(FileNotFoundError, match="create it first"):
        write_archive(tmp_path / "no" / "x.npz", *args)
    assert good.read_bytes() == old


def test_object_member_gives_no_allow_pickle_hint(good, tmp_path):
    """issue 16 defect 10: a pickled member is reported as such, without numpy's allow_pickle= advice."""
    with np.load(good) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["a"] = np.array([{"x": 1}], dtype=object)
    p = tmp_path / "obj.npz"
    np.savez(p, **arrays)
    with pytest.raises(ValueError, match="pickled Python objects") as info:
        read_archive(p, **KW)
    assert "allow_pickle" not in str(info.value)
    text = tmp_path / "text.npz"
    text.write_text("x,y,z\n1,2,3\n")
    with pytest.raises(ValueError, match="not a readable .npz") as info:
        read_archive(text, **KW)
    assert "allow_pickle" not in str(info.value)
