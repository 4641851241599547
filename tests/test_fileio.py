"""auvgp_env.fileio: the one output rule (atomic, no input replaced, no special file, --force) and open_npz."""

from __future__ import annotations

import os
import socket
import stat
import subprocess
import sys
import textwrap
import zipfile

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from auvgp_env.fileio import atomic_write, check_output, ensure_output_dir, load_npy, open_npz, write_bytes, write_text


def _leftovers(folder) -> list[str]:
    """Temporary files left in ``folder``."""
    return [n for n in os.listdir(folder) if n.endswith(".tmp")]


def test_write_new_file_and_mode(tmp_path):
    p = write_text(tmp_path / "a.txt", "hello")
    assert p.read_text() == "hello"
    # Not mkstemp's private 0600: the usual umask-derived mode of a new file.
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(os.stat(p).st_mode) == 0o666 & ~umask
    assert _leftovers(tmp_path) == []


def test_existing_needs_force(tmp_path):
    p = tmp_path / "a.bin"
    p.write_bytes(b"old")
    with pytest.raises(FileExistsError, match="--force"):
        write_bytes(p, b"new")
    assert p.read_bytes() == b"old"
    write_bytes(p, b"new", force=True)
    assert p.read_bytes() == b"new"
    assert _leftovers(tmp_path) == []


@pytest.mark.parametrize("exc", [RuntimeError("boom"), KeyboardInterrupt(), SystemExit(3), OSError(28, "No space left")])
def test_failing_writer_keeps_old_file_and_no_temp(tmp_path, exc):
    """issue 16 defect 2: an interrupted write leaves the older output intact and no temp file."""
    p = tmp_path / "out.npz"
    p.write_bytes(b"the older, valid output")

    def write(f):
        f.write(b"partial" * 1000)
        raise exc

    with pytest.raises(type(exc) if not isinstance(exc, OSError) else OSError):
        atomic_write(p, write, force=True)
    assert p.read_bytes() == b"the older, valid output"
    assert _leftovers(tmp_path) == []


def test_oserror_names_the_target(tmp_path):
    def write(f):
        raise OSError(28, "No space left on device")

    with pytest.raises(OSError, match=r"out\.bin.*No space left"):
        atomic_write(tmp_path / "out.bin", write)


def test_refuses_inputs_including_links(tmp_path):
    """issue 16 defect 3: an output that resolves to an input is refused (same path, symlink, hard link)."""
    src = tmp_path / "a.npz"
    src.write_bytes(b"input")
    (tmp_path / "link.npz").symlink_to(src)
    os.link(src, tmp_path / "hard.npz")
    for out in (src, tmp_path / "link.npz", tmp_path / "hard.npz", tmp_path / "." / "a.npz"):
        with pytest.raises(ValueError, match="input file"):
            write_bytes(out, b"x", inputs=[src], force=True)
    assert src.read_bytes() == b"input"


def test_symlink_target_is_followed(tmp_path):
    real = tmp_path / "real.txt"
    real.write_text("old")
    link = tmp_path / "link.txt"
    link.symlink_to(real)
    write_text(link, "new", force=True)
    assert link.is_symlink() and real.read_text() == "new"


def test_refuses_special_files(tmp_path):
    """issue 16 defect 4: a directory, device, fifo or socket is never replaced."""
    d = tmp_path / "d"
    d.mkdir()
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    sock_path = tmp_path / "s.sock"
    s = socket.socket(socket.AF_UNIX)
    s.bind(os.fspath(sock_path))
    try:
        for target, kind in ((d, "directory"), (fifo, "fifo"), (sock_path, "socket"), ("/dev/null", "device")):
            with pytest.raises(ValueError, match=kind):
                write_bytes(target, b"x", force=True)
    finally:
        s.close()
    assert d.is_dir() and stat.S_ISFIFO(os.stat(fifo).st_mode)
    if os.path.exists("/dev/full"):
        with pytest.raises(ValueError, match="character device"):
            write_bytes("/dev/full", b"x", force=True)
        assert stat.S_ISCHR(os.stat("/dev/full").st_mode)


def test_refuses_missing_folder_and_folder_names(tmp_path):
    """issue 16 defects 4 and 9: a missing parent is refused (never created); 'dir/' is named a folder."""
    with pytest.raises(FileNotFoundError, match="create it first"):
        write_bytes(tmp_path / "nope" / "x.map", b"x")
    assert not (tmp_path / "nope").exists()
    for name in (f"{tmp_path}/", f"{tmp_path}/sub/", "."):
        with pytest.raises(ValueError, match="names a folder"):
            check_output(name)


def test_sigkill_during_write_keeps_old(tmp_path):
    """issue 16 defect 2: SIGKILL in the middle of a write leaves the old file byte-identical."""
    p = tmp_path / "m.npz"
    p.write_bytes(b"old" * 100)
    code = textwrap.dedent(f"""
        import os, signal
        from auvgp_env.fileio import atomic_write
        def w(f):
            f.write(b"x" * 100000)
            f.flush()
            os.kill(os.getpid(), signal.SIGKILL)
        atomic_write({os.fspath(p)!r}, w, force=True)
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=60)
    assert r.returncode == -9
    assert p.read_bytes() == b"old" * 100
    # SIGKILL cannot be cleaned up after: the orphan is a hidden temp file, never the output.
    assert all(n.startswith(".m.npz.") for n in _leftovers(tmp_path))


@given(st.binary(min_size=0, max_size=5000), st.binary(min_size=0, max_size=50))
def test_roundtrip_random_payloads(tmp_path_factory, data, old):
    folder = tmp_path_factory.mktemp("rt")
    p = folder / "f.bin"
    p.write_bytes(old)
    write_bytes(p, data, force=True)
    assert p.read_bytes() == data
    assert _leftovers(folder) == []


def test_ensure_output_dir(tmp_path):
    d = ensure_output_dir(tmp_path / "out")
    assert d.is_dir()
    assert ensure_output_dir(tmp_path / "out") == d  # an existing folder is fine (commands rerun)
    with pytest.raises(FileNotFoundError, match="create it first"):
        ensure_output_dir(tmp_path / "a" / "b")
    (tmp_path / "f").write_text("x")
    with pytest.raises(ValueError, match="not a folder"):
        ensure_output_dir(tmp_path / "f")


def test_open_npz_errors(tmp_path):
    """issue 16 defects 9 and 10: truncated / text .npz give one line without an allow_pickle hint."""
    good = tmp_path / "g.npz"
    np.savez(good, a=np.arange(1000.0))
    with open_npz(good) as z:
        assert np.array_equal(z["a"], np.arange(1000.0))
    text = tmp_path / "t.npz"
    text.write_text("x y z\n1 2 3\n")
    trunc = tmp_path / "tr.npz"
    trunc.write_bytes(good.read_bytes()[:-40])
    npy = tmp_path / "p.npz"
    np.save(npy.with_suffix(".npy"), np.zeros(3))
    npy.write_bytes(npy.with_suffix(".npy").read_bytes())
    pick = tmp_path / "o.npz"
    np.savez(pick, a=np.array([{"x": 1}], dtype=object))
    for p, pat in ((text, "not an .npz"), (trunc, "corrupted|not an .npz"), (npy, "plain .npy"), (pick, "pickled")):
        with pytest.raises(ValueError, match=pat) as ei:
            with open_npz(p, what="mission", hint="rerun auvgp simulate") as z:
                {k: z[k] for k in z.files}
        assert "allow_pickle" not in str(ei.value) and "rerun auvgp simulate" in str(ei.value)
    with pytest.raises(FileNotFoundError):
        with open_npz(tmp_path / "missing.npz"):
            pass


def test_open_npz_damaged_member(tmp_path):
    """A member whose compressed bytes are damaged (zlib / CRC error) is reported as corrupted."""
    p = tmp_path / "c.npz"
    np.savez_compressed(p, a=np.random.default_rng(0).normal(size=5000))
    raw = bytearray(p.read_bytes())
    with zipfile.ZipFile(p) as zf:
        info = zf.infolist()[0]
    mid = info.header_offset + 30 + len(info.filename) + 200
    raw[mid:mid + 50] = bytes(50)
    p.write_bytes(bytes(raw))
    with pytest.raises(ValueError, match="corrupted"):
        with open_npz(p) as z:
            z["a"]


def test_open_npz_passes_callers_errors(tmp_path):
    p = tmp_path / "g.npz"
    np.savez(p, a=np.zeros(2))
    with pytest.raises(ValueError, match="^mine$"):
        with open_npz(p):
            raise ValueError("mine")


def test_load_npy_errors(tmp_path):
    """issue 16 defect 10: a text / zip / pickled / truncated .npy is one line without an allow_pickle hint."""
    good = tmp_path / "g.npy"
    np.save(good, np.arange(100.0))
    assert np.array_equal(load_npy(good), np.arange(100.0))
    (tmp_path / "t.npy").write_text("1 2 3\n")
    np.savez(tmp_path / "z.npy", a=np.zeros(2))
    os.replace(tmp_path / "z.npy.npz", tmp_path / "z.npy")
    np.save(tmp_path / "o.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    (tmp_path / "tr.npy").write_bytes(good.read_bytes()[:-100])
    for name, pat in (("t.npy", "not a .npy"), ("z.npy", "zip"), ("o.npy", "pickled"), ("tr.npy", "truncated")):
        with pytest.raises(ValueError, match=pat) as ei:
            load_npy(tmp_path / name, hint="make it with numpy.save")
        assert "allow_pickle" not in str(ei.value) and str(ei.value).endswith("make it with numpy.save")


# ---------------------------------------------------------------------------- compressed text (issue 15)
def _compress(path, text: bytes, comp: str):
    import bz2
    import gzip
    import lzma
    if comp == ".zip":
        with zipfile.ZipFile(path, "w") as zf:
            zf.writestr("inner.csv", text)
    else:
        path.write_bytes({".gz": gzip.compress, ".bz2": bz2.compress, ".xz": lzma.compress}[comp](text))


@pytest.mark.parametrize("comp", [".gz", ".bz2", ".xz", ".zip"])
def test_open_text_reads_every_compression_and_names_a_damaged_one(tmp_path, comp):
    from auvgp_env.fileio import COMPRESSIONS, open_text, read_text, split_compression
    assert comp in COMPRESSIONS
    text = "lon,lat,depth\n1.5,2.5,30\n" * 100
    p = tmp_path / f"s.csv{comp}"
    _compress(p, text.encode(), comp)
    assert split_compression(p) == (".csv", comp)
    assert read_text(p) == text
    with open_text(p) as fh:
        assert fh.readline() == "lon,lat,depth\n"
    bad = tmp_path / f"bad.csv{comp}"
    bad.write_bytes(p.read_bytes()[: len(p.read_bytes()) // 2])  # truncated
    with pytest.raises(ValueError, match=rf"{bad.name}.*not a readable \{comp} archive: corrupted or truncated"):
        read_text(bad, what="point file")
    junk = tmp_path / f"junk.csv{comp}"
    junk.write_bytes(b"not compressed at all\n")
    with pytest.raises(ValueError, match="corrupted or truncated"):
        read_text(junk)


def test_open_text_plain_missing_and_multi_member_zip(tmp_path):
    from auvgp_env.fileio import read_text, split_compression
    plain = tmp_path / "a.XYZ"
    plain.write_bytes(b"1 2 3\n\xff\n")
    assert read_text(plain) == "1 2 3\n\ufffd\n"  # undecodable bytes replaced, as before
    assert split_compression(plain) == (".xyz", None) and split_compression("x.CSV.GZ") == (".csv", ".gz")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        read_text(tmp_path / "missing.csv.gz")
    two = tmp_path / "two.zip"
    with zipfile.ZipFile(two, "w") as zf:
        zf.writestr("a.csv", "1,2,3\n")
        zf.writestr("b.csv", "1,2,3\n")
    with pytest.raises(ValueError, match="exactly one text file"):
        read_text(two)
