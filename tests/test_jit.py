"""The compiled kernels' cache: folder choice, warm stamp, read-only installations, stale caches."""

from __future__ import annotations

import io
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

from craniosim import jit

PKG = Path(jit.__file__).resolve().parent


def _unusable(path: Path) -> Path:
    """A path no folder can be made at, even by root: it lies under a regular file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("not a folder")
    return path / "sub"


def _package_copy(tmp_path: Path, writable: bool) -> Path:
    """A copy of the package whose kernel folders cannot hold a cache unless ``writable``."""
    root = tmp_path / "site"
    shutil.copytree(PKG, root / "craniosim", ignore=shutil.ignore_patterns("__pycache__"))
    if not writable:
        for src in jit.KERNEL_SOURCES:
            (root / "craniosim" / src).parent.joinpath("__pycache__").write_text("read-only installation")
    return root


def test_user_setting_is_kept():
    env = {"NUMBA_CACHE_DIR": "/my/cache"}
    assert jit.configure_cache(env) == Path("/my/cache") and env == {"NUMBA_CACHE_DIR": "/my/cache"}


def test_writable_sources_keep_numbas_default(tmp_path):
    env: dict = {}
    assert jit.configure_cache(env, package_dir=_package_copy(tmp_path, True) / "craniosim") is None
    assert "NUMBA_CACHE_DIR" not in env


def test_unwritable_package_uses_the_user_cache_then_the_temp_folder(tmp_path):
    pkg = _package_copy(tmp_path, False) / "craniosim"
    env = {"XDG_CACHE_HOME": str(tmp_path / "xdg")}
    got = jit.configure_cache(env, package_dir=pkg)
    assert got == tmp_path / "xdg" / "craniosim" / "numba" and env["NUMBA_CACHE_DIR"] == str(got)
    assert got.is_dir()
    env = {"XDG_CACHE_HOME": str(_unusable(tmp_path / "file"))}
    got = jit.configure_cache(env, package_dir=pkg)
    assert got is not None and got.is_dir() and got.name.startswith("craniosim-numba-")
    assert env["NUMBA_CACHE_DIR"] == str(got)


def test_stamp_missing_or_stale_means_cold(tmp_path, monkeypatch):
    """A cold or stale cache is warmed once, with a one-line note, then counts as warm."""
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "cache"))
    assert jit.cache_dir() == tmp_path / "cache" and not jit.is_warm()
    note = io.StringIO()
    assert jit.ensure_warm(note) > 0.0
    assert note.getvalue().count("\n") == 1 and "compiling" in note.getvalue()
    assert jit.is_warm()
    quiet = io.StringIO()
    assert jit.ensure_warm(quiet) == 0.0 and quiet.getvalue() == ""
    stamp = tmp_path / "cache" / jit.STAMP_NAME
    data = json.loads(stamp.read_text())
    data["sources"]["msc.py"][1] += 1  # the kernel source changed since the warm-up
    stamp.write_text(json.dumps(data))
    assert not jit.is_warm()
    stamp.write_text("{not json")
    assert not jit.is_warm()


def test_read_only_installation_caches_in_the_user_folder(tmp_path):
    """A package folder that cannot hold numba's cache: the kernels compile into the
    user's cache folder, and the next process loads them from there."""
    root = _package_copy(tmp_path, False)
    env = dict(os.environ, PYTHONPATH=str(root), XDG_CACHE_HOME=str(tmp_path / "xdg"), NUMBA_DEBUG_CACHE="1")
    env.pop("NUMBA_CACHE_DIR", None)
    code = ("import json, os, craniosim.jit as j\n"
            "assert j.PACKAGE_DIR.parent == __import__('pathlib').Path(os.environ['PYTHONPATH'])\n"
            "r = j.warmup()\n"
            "print(json.dumps([os.environ['NUMBA_CACHE_DIR'], r['stamped'], j.is_warm()]))\n")
    first = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert first.returncode == 0, first.stderr
    folder, stamped, warm = json.loads(first.stdout.strip().splitlines()[-1])
    assert folder == str(tmp_path / "xdg" / "craniosim" / "numba") and stamped and warm
    assert list(Path(folder).rglob("*.nbi")), "no kernel was cached"
    second = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert second.returncode == 0, second.stderr
    assert "data loaded" in second.stdout and "data saved" not in second.stdout
    # a stale cache (a kernel source edited since): numba recompiles, the stamp says cold
    src = root / "craniosim" / "tissue" / "kernels.py"  # the smallest kernel source (a quick recompile)
    src.write_text(src.read_text() + "\n# edited after the warm-up\n")
    stale = subprocess.run([sys.executable, "-c", "import craniosim.jit as j; print('warm', j.is_warm())\n" + code],
                           env=env, capture_output=True, text=True, timeout=300)
    assert stale.returncode == 0, stale.stderr
    assert "warm False" in stale.stdout and "data saved" in stale.stdout
    assert json.loads(stale.stdout.strip().splitlines()[-1])[1:] == [True, True]


def test_warmup_compiles_every_kernel_a_simulation_uses(model_dir, tmp_path):
    """After ``warmup()`` a simulation (a move and a rotation, its outputs written) adds
    no compiled signature to any kernel: the first ``simulate`` after ``craniosim warmup``
    loads everything from the cache and compiles nothing (once it compiled the springs'
    strain kernel, 0.2 s of the first run)."""
    code = (
        "import json, sys\n"
        "from numba.core.registry import CPUDispatcher\n"
        "import craniosim.jit as j\n"
        "j.warmup()\n"
        "import craniosim.msc, craniosim.reference.mss, craniosim.tissue.kernels, craniosim.elastic_kernels\n"
        "mods = (craniosim.msc, craniosim.reference.mss, craniosim.tissue.kernels, craniosim.elastic_kernels)\n"
        "def sigs():\n"
        "    return {f'{m.__name__}.{k}': sorted(map(str, v.signatures)) for m in mods\n"
        "            for k, v in vars(m).items() if isinstance(v, CPUDispatcher)}\n"
        "before = sigs()\n"
        "from craniosim.plan import preset\n"
        "from craniosim.report import write_result\n"
        "from craniosim.simulate import simulate\n"
        "from craniosim.tissue import load_model\n"
        "model = load_model(sys.argv[1])\n"
        "write_result(simulate(model, preset('setback', 6)), sys.argv[2] + '/a', pictures=False)\n"
        "write_result(simulate(model, preset('mouth_opening', 10)), sys.argv[2] + '/b', pictures=False, n_frames=2)\n"
        "after = sigs()\n"
        "print(json.dumps([sorted(before), {k: v for k, v in after.items() if v != before.get(k)}]))\n"
    )
    out = subprocess.run([sys.executable, "-c", code, str(model_dir), str(tmp_path)], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr
    kernels, new = json.loads(out.stdout.strip().splitlines()[-1])
    assert "craniosim.msc._strain" in kernels and "craniosim.msc._propagate_consistent" in kernels
    assert "craniosim.elastic_kernels.smoothed_stiffness_kernel" in kernels
    assert new == {}, f"compiled after warmup: {new}"
