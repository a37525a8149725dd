"""The command line: entry points, build errors, exit status and no partial output."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from craniosim.cli import main


def test_python_dash_m_runs():
    out = subprocess.run([sys.executable, "-m", "craniosim", "--version"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.startswith("craniosim ")


def test_usage_error_is_one_line_with_status_2(capsys):
    assert_exit = pytest.raises(SystemExit)
    with assert_exit as exc:
        main(["simulate"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("craniosim: error:") and len(err.splitlines()) == 1


@pytest.mark.parametrize("args, fragment", [
    (["--upper-centre", "0,-400,0"], "centre"),
    (["--lip-z", "400"], "lip"),
    (["--bone-hu", "5000"], "bone"),
])
def test_build_errors_exit_2_without_output(tmp_path, capsys, args, fragment):
    out = tmp_path / "model"
    assert main(["build", "phantom", "--out", str(out), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("craniosim: error:") and fragment in err.lower() and len(err.splitlines()) == 1, err
    assert not out.exists()


def test_build_writes_model_and_summary(tmp_path, capsys):
    out = tmp_path / "model"
    assert main(["build", "phantom", "--out", str(out), "--lip-z", "-62"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["landmarks"]["lip_z"] == -62.0
    assert summary["landmarks"]["source"]["lip_z"] == "user"
    assert summary["prisms_inverted"] == 0
    assert (out / "model.vtu").stat().st_size > 10000 and (out / "model.npz").is_file()
    assert "nodes" in capsys.readouterr().out


def test_missing_model_folder(tmp_path, capsys):
    assert main(["simulate", str(tmp_path / "nope"), "--preset", "setback", "--out", str(tmp_path / "o")]) == 2
    assert "nope" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("command, fragment", [
    (["build", "{missing}", "--out", "{out}", "--materials", "{missing_json}"], "materials"),
    (["build", "{missing}", "--out", "{out}", "--max-thickness", "0.2"], "--max-thickness"),
    (["build", "{missing}", "--out", "{out}", "--skin-faces", "-5"], "--skin-faces"),
    (["surfaces", "{missing}", "--out", "{out}", "--bone-faces", "-1"], "--bone-faces"),
    (["build", "{missing}", "--out", "{out}", "--skin-step", "0"], "--skin-step must be a whole number of voxels"),
    (["surfaces", "{missing}", "--out", "{out}", "--bone-step", "-2"], "--bone-step must be a whole number of voxels"),
    (["simulate", "{missing}", "--preset", "setback", "--out", "{out}", "--frames", "0"], "frames"),
    (["simulate", "{missing}", "--plan", "{missing_json}", "--out", "{out}"], "plan file"),
])
def test_option_errors_come_before_any_heavy_work(tmp_path, capsys, command, fragment):
    """Bad options are reported before the CT or model is read: here the CT / model does
    not even exist, and the message names the option, not the missing input."""
    names = {"missing": str(tmp_path / "no_such_input"), "out": str(tmp_path / "out"),
             "missing_json": str(tmp_path / "no_such.json")}
    assert main([c.format(**names) for c in command]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("craniosim: error:") and fragment in err and "no_such_input" not in err, err
    assert not (tmp_path / "out").exists()


def test_contour_steps_reach_the_surface_options():
    from craniosim.cli import _surface_options, build_parser

    for command in ("build", "surfaces"):
        args = build_parser().parse_args([command, "phantom", "--out", "x", "--skin-step", "2", "--bone-step", "3"])
        opts = _surface_options(args)
        assert (opts.skin_step, opts.bone_step) == (2, 3), command


def test_cli_defaults_are_the_pipeline_defaults():
    """The command line restates no default: each comes from craniosim.pipeline."""
    import inspect

    from craniosim.cli import build_parser
    from craniosim.pipeline import SegmentOptions, SurfaceOptions, TissueOptions
    from craniosim.segment import segment
    from craniosim.surface import extract_surfaces
    from craniosim.tissue import build_tissue

    args = build_parser().parse_args(["build", "phantom", "--out", "x"])
    for opts in (SegmentOptions(), SurfaceOptions(), TissueOptions()):
        for name, value in vars(opts).items():
            if hasattr(args, name):
                assert getattr(args, name) == value, name
    # and the option dataclasses agree with the stage functions' own defaults
    for fn, opts in ((segment, SegmentOptions()), (extract_surfaces, SurfaceOptions()), (build_tissue, TissueOptions())):
        for name, p in inspect.signature(fn).parameters.items():
            if p.default is not inspect.Parameter.empty and hasattr(opts, name) and name != "layers":
                assert getattr(opts, name) == p.default, (fn.__name__, name)
    assert TissueOptions().layers == 3 and inspect.signature(build_tissue).parameters["layers"].default is None  # None = 3


def test_console_exits_without_teardown_once_main_is_done(tmp_path):
    """The ``craniosim`` command ends with os._exit after main: its printed table reaches a
    pipe whole, its files are written and its status is main's (0, and 2 for a bad input)."""
    out = tmp_path / "v"
    r = subprocess.run([sys.executable, "-m", "craniosim", "validate", "phantom", "--out", str(out)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert "BSSO setback 6 mm" in r.stdout and "inside" in r.stdout and r.stdout.rstrip().endswith("report.html")
    assert json.loads((out / "validation.json").read_text())["rows"]
    bad = subprocess.run([sys.executable, "-m", "craniosim", "simulate", str(tmp_path / "none"), "--preset", "setback",
                          "--out", str(tmp_path / "o")], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "no such model" in bad.stderr


def test_console_waits_for_threads_still_running(monkeypatch):
    """With another thread alive (a server, a Dask cluster closing) the command exits the
    normal way, which waits for it; otherwise by os._exit with main's status."""
    import threading

    from craniosim import cli

    monkeypatch.setattr(cli, "main", lambda: 3)
    exits = []
    monkeypatch.setattr("os._exit", lambda rc: exits.append(rc))
    stop = threading.Event()
    t = threading.Thread(target=stop.wait)
    t.start()
    try:
        with pytest.raises(SystemExit) as exc:
            cli.console()
        assert exc.value.code == 3 and exits == []
    finally:
        stop.set()
        t.join()
    monkeypatch.setattr(threading, "active_count", lambda: 1)  # other tests may leave pool threads behind
    cli.console()
    assert exits == [3]


def test_a_command_runs_with_fewer_older_collections_and_restores_the_thresholds(monkeypatch):
    """Python's collector visits the older generations less often while a command runs
    (cli.GC_OLDER_THRESHOLDS), keeps the youngest's threshold, and gives the caller its
    own thresholds back, also when the command fails."""
    import gc

    from craniosim import cli
    from craniosim.errors import InputError

    seen = []

    def record(args):
        seen.append(gc.get_threshold())
        if len(seen) == 2:
            raise InputError("refused on purpose")
        return 0

    monkeypatch.setitem(cli._COMMANDS, "warmup", (cli._COMMANDS["warmup"][0], record))
    before = gc.get_threshold()
    try:
        gc.set_threshold(700, 10, 10)  # CPython's defaults
        assert main(["warmup"]) == 0
        assert gc.get_threshold() == (700, 10, 10)
        gc.set_threshold(500, 300, 7)  # a caller's own: never lowered
        assert main(["warmup"]) == 2
        assert gc.get_threshold() == (500, 300, 7)
    finally:
        gc.set_threshold(*before)
    assert seen == [(700, 100, 100), (500, 300, 100)]


def test_simulate_draws_the_pictures_that_need_no_solve_while_it_solves(monkeypatch, model_dir, tmp_path):
    """``simulate`` (like ``demo``) hands its picture worker the model and the plan, so that
    the child draws the pre-operative views and the bone while the caller solves."""
    import craniosim.report as rep

    class Started(Exception):
        pass

    seen = {}

    def start(size=(800, 800), early=None):
        seen["early"] = early
        raise Started

    monkeypatch.setattr(rep, "start_pictures", start)
    with pytest.raises(Started):
        main(["-q", "simulate", str(model_dir), "--preset", "genioplasty", "--amount", "3", "--out", str(tmp_path / "o")])
    early = seen["early"](size=(64, 64))
    assert isinstance(early, rep.EarlyPictures) and early.size == (64, 64) and early.drawn is None
    assert early.moved_faces.any() and "chin" in " ".join(early.segment_names)
    assert not (tmp_path / "o").exists()
    seen.clear()
    main(["-q", "simulate", str(model_dir), "--preset", "setback", "--no-pictures", "--out", str(tmp_path / "n")])
    assert "early" not in seen  # no pictures: no worker


def test_warmup_caches_the_phantoms_voxels_and_the_demo_reads_them(monkeypatch, tmp_path, capsys):
    """``craniosim warmup`` samples the demo's phantom into the cache folder; ``demo`` and
    the ``phantom`` input then read it instead of sampling (the same voxels)."""
    import numpy as np

    import craniosim.jit as jit
    import craniosim.phantom as phantom

    monkeypatch.setattr(jit, "cache_dir", lambda: tmp_path)
    assert main(["warmup"]) == 0
    out = capsys.readouterr().out
    assert "phantom voxels ready in " in out and str(tmp_path / "phantom") in out and "not writable" not in out
    (cached,) = (tmp_path / "phantom").iterdir()
    assert cached.name.startswith("phantom-v0-1mm-")

    class Read(Exception):
        pass

    make = phantom.make_phantom

    def make_phantom(*a, **kw):
        assert kw.get("cache") is True
        vol = make(*a, **kw).volume
        assert np.array_equal(vol.hu, phantom._MAT_HU_F32[np.load(cached)])
        raise Read

    def no_sampling(*args):
        raise AssertionError("sampled although cached")

    monkeypatch.setattr(phantom, "_sample_blocks", no_sampling)
    monkeypatch.setattr(phantom, "make_phantom", make_phantom)
    for argv in (["demo", "--out", str(tmp_path / "d")], ["build", "phantom", "--out", str(tmp_path / "b")]):
        with pytest.raises(Read):
            main(["-q", *argv])
    assert not (tmp_path / "d").exists() and not (tmp_path / "b").exists()
