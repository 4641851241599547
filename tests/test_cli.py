"""The ``auvgp`` CLI's file and signal rules (issue 16 defects 2, 3, 4, 9): outputs never replace inputs,
special files or existing files without --force; one-line errors; SIGINT/SIGTERM stop cleanly."""

from __future__ import annotations

import os
import signal
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from auvgp_env.cli import main
from auvgp_env.envs.default_maps import default_map_path
from auvgp_env.sim.mission import Mission
from maps.svgp_map import SVGPMap
from maps.svgp_model import make_model

MAP = str(default_map_path("di"))


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    """A small mission, a point cloud and a paper-layout checkpoint."""
    d = tmp_path_factory.mktemp("cli")
    mission = d / "m.npz"
    assert main(["simulate", "--out", str(mission), "--transect", "--length", "30", "--beams", "16"]) == 0
    rng = np.random.default_rng(0)
    xy = rng.uniform(0, 100, (300, 2))
    cloud = d / "c.xyz"
    np.savetxt(cloud, np.column_stack([xy, -30 + np.sin(xy[:, 0] / 20)]))
    model, lik = make_model(torch.rand(12, 2, dtype=torch.float64) * 100, nu=2.5, ard=True)
    st = {k: v.clone() for k, v in model.state_dict().items()}
    st["likelihood.noise_covar.raw_noise"] = lik.state_dict()["noise_covar.raw_noise"].clone()
    ck = d / "paper.pth"
    torch.save(st, ck)
    return {"mission": mission, "cloud": cloud, "checkpoint": ck, "dir": d}


def _one_line_error(capsys, *words: str) -> str:
    """The CLI's stderr: exactly one line, containing ``words``."""
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    for w in words:
        assert w in err, err
    return err


def test_outputs_never_replace_their_inputs(files, capsys, tmp_path):
    """issue 16 defect 3: propagate a --out a, localize --mission b --out b, train-map c --out c,
    import-map ck --out ck are refused (exit 2, one line) and the inputs are untouched; a symlink to the
    input is refused too."""
    m, c, ck = files["mission"], files["cloud"], files["checkpoint"]
    before = {p: p.read_bytes() for p in (m, c, ck)}
    link = tmp_path / "link.npz"
    link.symlink_to(m)
    cases = [
        ["propagate", str(m), "--out", str(m), "--force"],
        ["propagate", str(m), "--out", str(link), "--force"],
        ["localize", "--map", MAP, "--mission", str(m), "--out", str(m), "--force"],
        ["train-map", str(c), "--out", str(c), "--force", "--quiet"],
        ["import-map", str(ck), "--out", str(ck), "--force"],
        ["calibrate-map", MAP, str(c), "--out", str(c), "--force"],
    ]
    for argv in cases:
        assert main(argv) == 2, argv
        _one_line_error(capsys, "input file")
    assert {p: p.read_bytes() for p in before} == before
    assert Mission.load(m).n_pings > 0


def test_existing_outputs_need_force(files, capsys, tmp_path):
    """issue 16 defect 3: an existing output is refused without --force (the message says so), then
    replaced with it."""
    out = tmp_path / "ui.npz"
    out.write_bytes(b"precious")
    assert main(["propagate", str(files["mission"]), "--out", str(out)]) == 2
    _one_line_error(capsys, "already exists", "--force")
    assert out.read_bytes() == b"precious"
    assert main(["propagate", str(files["mission"]), "--out", str(out), "--force"]) == 0
    assert out.read_bytes() != b"precious"
    sim = tmp_path / "s.npz"
    sim.write_bytes(b"old")
    assert main(["simulate", "--out", str(sim), "--transect", "--length", "15", "--beams", "8"]) == 2
    _one_line_error(capsys, "--force")
    assert sim.read_bytes() == b"old"
    # localize checks both of its files before running: an existing <stem>.json alone is enough.
    (tmp_path / "loc.json").write_text("{}")
    assert main(["localize", "--map", MAP, "--mission", str(files["mission"]), "--out", str(tmp_path / "loc.npz")]) == 2
    _one_line_error(capsys, "loc.json", "--force")
    assert not (tmp_path / "loc.npz").exists()


def test_special_targets_and_missing_folders(files, capsys, tmp_path):
    """issue 16 defects 4 and 9: --out /dev/full, a folder, dir/ and a missing folder are one-line refusals
    for every command; nothing is created and the device stays a device."""
    m, c, ck = str(files["mission"]), str(files["cloud"]), str(files["checkpoint"])
    missing = tmp_path / "nonexistent"
    commands = {
        "simulate": ["simulate", "--transect", "--length", "15", "--beams", "8"],
        "propagate": ["propagate", m],
        "train-map": ["train-map", c, "--quiet", "--steps", "2"],
        "import-map": ["import-map", ck],
        "localize": ["localize", "--map", MAP, "--mission", m],
        # The cloud stands in for held-out soundings; the output is checked before the map is read.
        "calibrate-map": ["calibrate-map", MAP, c],
    }
    targets = [(str(missing / "x.npz"), "create it first"), (f"{tmp_path}/", "names a folder"),
               (str(tmp_path), "directory")]
    if os.path.exists("/dev/full"):
        targets.append(("/dev/full", "character device"))
    for name, argv in commands.items():
        for target, words in targets:
            assert main([*argv, "--out", target, "--force"]) == 2, (name, target)
            _one_line_error(capsys, words)
    assert not missing.exists()
    if os.path.exists("/dev/full"):
        assert stat.S_ISCHR(os.stat("/dev/full").st_mode)
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_truncated_and_text_npz_inputs_are_one_line(files, capsys, tmp_path):
    """issue 16 defects 9 and 10: a truncated mission and a text file named .npz give one line without
    an allow_pickle= hint, for propagate, localize and train-map."""
    trunc = tmp_path / "trunc.npz"
    trunc.write_bytes(files["mission"].read_bytes()[:5000])
    text = tmp_path / "text.npz"
    text.write_text("x y z\n1 2 3\n")
    for bad in (trunc, text):
        for argv in (["propagate", str(bad), "--out", str(tmp_path / "o.npz")],
                     ["localize", "--map", MAP, "--mission", str(bad), "--out", str(tmp_path / "o.npz")],
                     ["train-map", str(bad), "--out", str(tmp_path / "o.map"), "--quiet"]):
            assert main(argv) == 2, argv
            err = _one_line_error(capsys, str(bad))
            assert "allow_pickle" not in err and ("corrupted" in err or "truncated" in err), err


def _python(code: str) -> subprocess.Popen[str]:
    """A child Python running ``code`` with pipes (the repository on its path)."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env, cwd=Path(__file__).resolve().parents[1])


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_during_startup_is_one_line(tmp_path, sig, code):
    """issue 16 defect 9: SIGINT (or SIGTERM) while the subcommand's modules (torch) are imported prints
    "interrupted" and exits 130 (143), without a traceback."""
    # "ready" is printed from inside main() (its first call), so the signal cannot land before it;
    # the first module import after it is made slow (a 20 s sleep), so that on a loaded machine the
    # signal cannot land after the command has already finished either. SIGINT is reset to Python's
    # default first: a child of a shell's background job inherits it ignored.
    p = _python("import sys, time, importlib, signal\n"
                "signal.signal(signal.SIGINT, signal.default_int_handler)\n"
                "import auvgp_env.cli as cli\nfind = cli._available\n"
                "cli._available = lambda: (print('ready', flush=True), find())[1]\n"
                "_imp, _slow = importlib.import_module, [True]\n"
                "def _import(*a, **k):\n"
                "    if _slow:\n"
                "        _slow.clear()\n"
                "        time.sleep(20)\n"
                "    return _imp(*a, **k)\n"
                "importlib.import_module = _import\n"
                f"sys.exit(cli.main(['train-map', 'x.xyz', '--out', {str(tmp_path / 'm.map')!r}]))")
    assert p.stdout is not None and p.stdout.readline().strip() == "ready"
    p.send_signal(sig)  # main() is running: parsing and importing maps.train (torch) take seconds
    _, err = p.communicate(timeout=120)
    assert p.returncode == code, err
    assert err.strip() == "interrupted"


def test_sigterm_during_train_map_keeps_the_best_map(files, tmp_path):
    """issue 16 defect 9: SIGTERM in the middle of training is handled like SIGINT: the best map so far
    is written (atomically) and loads; no temporary file is left."""
    out = tmp_path / "best.map"
    p = _python("import sys\nfrom auvgp_env.cli import main\n"
                f"sys.exit(main(['train-map', {str(files['cloud'])!r}, '--out', {str(out)!r}, '--inducing', '16', "
                "'--batch', '64', '--steps', '1000000', '--no-stopping']))")
    err: list[str] = []
    assert p.stderr is not None
    fd = p.stderr.fileno()  # raw reads: tqdm redraws with "\r", so there are no lines to wait for
    reader = threading.Thread(target=lambda: err.extend(b.decode(errors="replace") for b in iter(
        lambda: os.read(fd, 4096), b"")), daemon=True)
    reader.start()
    deadline = time.monotonic() + 120
    # tqdm's bar on stderr ("step/s") shows that the training loop runs.
    while not any(u in "".join(err) for u in ("step/s", "s/step")) and time.monotonic() < deadline:
        time.sleep(0.2)
        assert p.poll() is None, "".join(err)
    time.sleep(1.0)
    p.send_signal(signal.SIGTERM)
    p.wait(timeout=120)
    reader.join(timeout=10)
    text = "".join(err)
    assert p.returncode == 0, text
    m = SVGPMap.load(out)
    assert m.metadata["stopped_by"] == "interrupted" and m.metadata["steps"] > 0
    assert "training interrupted" in text
    assert not [n for n in os.listdir(tmp_path) if n.endswith(".tmp")]


def test_sigkill_during_simulate_keeps_a_valid_mission(tmp_path):
    """issue 16 defect 2: SIGKILL at any moment of `simulate --force` over an existing mission leaves a
    mission that loads (the old one or the complete new one), never a damaged file."""
    out = tmp_path / "m.npz"
    assert main(["simulate", "--out", str(out), "--transect", "--length", "15", "--beams", "8"]) == 0
    old = out.read_bytes()
    for delay in (0.5, 1.5, 3.0):
        p = subprocess.Popen([sys.executable, "-m", "auvgp_env.cli", "simulate", "--out", str(out), "--force",
                              "--seed", "7", "--length", "60", "--transect", "--beams", "64"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(delay)
        p.kill()
        p.wait(timeout=60)
        data = out.read_bytes()
        m = Mission.load(out)  # raises if damaged
        assert data == old or m.metadata["seed"] == 7


def test_train_map_names_the_map_frame_crs(tmp_path, capsys):
    """issue 15: train-map's stderr says which CRS the map frame is in (lon/lat → local TM, --crs, plain metres)."""
    pytest.importorskip("pyproj")
    rng = np.random.default_rng(0)
    lonlat = tmp_path / "ll.csv"
    lon, lat = 11.5 + rng.uniform(0, 0.01, 200), 58.2 + rng.uniform(0, 0.01, 200)
    np.savetxt(lonlat, np.column_stack([lon, lat, -30 + 10 * (lon - 11.5)]), delimiter=",", header="lon,lat,z",
               comments="")
    utm = tmp_path / "utm.xyz"
    np.savetxt(utm, np.column_stack([500_000 + rng.uniform(0, 500, 200), 6_500_000 + rng.uniform(0, 500, 200),
                                     np.full(200, -30.0)]))
    plain = tmp_path / "c.xyz"
    np.savetxt(plain, np.column_stack([rng.uniform(0, 100, (200, 2)), np.full(200, -30.0)]))
    cases = [([str(lonlat)], "map frame CRS: local transverse Mercator (pyproj) about 11.50"),
             ([str(utm), "--crs", "EPSG:32633"], "map frame CRS: projected EPSG:32633 (WGS 84 / UTM zone 33N)"),
             ([str(plain)], "map frame CRS: plain metres (no CRS)")]
    for i, (argv, words) in enumerate(cases):
        rc = main(["train-map", *argv, "--quiet", "--steps", "2", "--inducing", "8", "--out", str(tmp_path / f"{i}.map")])
        assert rc == 0
        assert words in capsys.readouterr().err
