"""What the user waits for: start-up, refused inputs, first and warm runs, pictures, build stages.

:func:`user_benchmark` times the ``craniosim`` command itself, each case a fresh process
(as a user runs it), ``repeats`` times, interleaved where two cases are compared, and
reports medians of the wall time and of the process CPU time (user + system, children
included: less affected by other programs on a shared machine). BLAS and OpenMP threads
are pinned to one in every child. Ratios are taken between cases measured in the same
run: start-up and every refused input against ``python -c "import numpy"``, the first
``simulate`` after ``craniosim warmup`` against a warm one, ``simulate`` with pictures
against ``--no-pictures``. :func:`format_user` prints the table with the CPU model and
the load average before and after.

The first run after a warm-up is measured as a user meets it, ``repeats`` times: each
cycle takes a new, empty numba cache folder (``NUMBA_CACHE_DIR``), runs ``craniosim
warmup`` into it, then ``simulate --no-pictures`` (the first run) and ``simulate
--no-pictures`` again (the warm run), each into a new output folder; then it waits,
idle, as long as the warm-up took, and runs ``simulate --no-pictures`` once more (the
warm run after the same pause). The first run is judged
against that one, so the two differ only in being first: both come after the same time
in which nothing of the command ran. A run right after another finds every file it reads
(the model, the libraries, the byte code, the kernels' cache) in the page cache; one after
a pause may not: a machine that reclaims memory proactively drops page-cache pages left
unused for a while (this project's virtual machines page out unmapped file pages idle
for 60 s: DAMON, ``/sys/kernel/mm/damon``), and the next run reads them from disk again,
compiled kernels or not. Measured on such a machine (vhf, ``simulate --no-pictures``,
warm kernels): right after a run 0 major page faults; after a 75 s sleep 19 faults, twice
the system time, +0.14 s; after a 72 s ``craniosim warmup`` 20 faults, +0.18 s, and with
``NUMBA_DEBUG_CACHE=1`` it only loads kernels (10 indexes, 10 kernels), so that cost is the
pause's, not a compile's. The table shows the first run against both warm runs, with the
disk reads (``ru_inblock``, 512-byte blocks) and major page faults of each. The table
gives the medians over the cycles (a single first run on a shared machine is one draw of
its load). ``simulate`` with pictures is judged against ``--no-pictures`` with both warm
in the same sense, after the cycles: one untimed run with pictures, then the two
interleaved ``repeats`` times, each into a new folder, each right after a run. Inside
the cycles the rendering libraries (VTK's rendering, the EGL window), which only a run
with pictures loads, sit unused through the pause and the warm-up, and are read from disk
again; measured 2026-12-18 06:28-06:30 (vhf): with pictures 1.77 s (44 major page
faults) after a 100 s pause and two runs without pictures, 1.57 s (none) right after one
with pictures; without pictures 1.43 s after the pause, 1.31 s right after a run. The
demo runs ``repeats`` times into one folder (``--overwrite``). The build
runs once untimed, then ``repeats`` times into the same folder: "warm" as issue 15 means
it, with the CT file and the libraries in the page cache (after a pause, the first build
reads them from disk: on vhf its CT load has taken 2.1 s against 0.3-0.5 s warm).
"""

from __future__ import annotations

import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ..errors import CraniosimError
from .machine import machine

__all__ = ["BUILD_STAGES", "ISSUE_FIGURES", "ISSUE_FILED", "PINNED_THREADS", "TARGETS", "build_remainder_s",
           "format_targets", "format_user", "issue_targets", "kernel_floor", "kernel_law", "kernel_ratios",
           "kernel_baseline", "median_run", "pictures_s", "pinned_env", "prepare_tree", "then_and_now",
           "time_command", "tree_env", "user_benchmark"]

#: Environment variables that pin BLAS / OpenMP thread pools to one thread.
PINNED_THREADS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS")


def pinned_env(**extra: str) -> dict[str, str]:
    """This process's environment with the BLAS / OpenMP threads pinned to one, and Python's
    bytecode caches on (``PYTHONDONTWRITEBYTECODE`` dropped: an installed package runs from
    its ``.pyc`` files, not by compiling its sources at every start).

    Parameters
    ----------
    **extra : str
        More variables to set.

    Returns
    -------
    dict of str to str

    Examples
    --------
    >>> pinned_env(FOO="1")["OPENBLAS_NUM_THREADS"], pinned_env(FOO="1")["FOO"]
    ('1', '1')
    """
    env = dict(os.environ)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    env.update({k: "1" for k in PINNED_THREADS})
    env.update(extra)
    return env


def tree_env(src: str | Path) -> dict[str, str]:
    """:func:`pinned_env` for running the ``craniosim`` of another source tree with this
    Python: ``PYTHONPATH`` set to its ``src`` folder and ``NUMBA_CACHE_DIR`` dropped (each
    tree compiles its kernels into its own cache, beside its sources).

    Parameters
    ----------
    src : str or Path
        The tree's ``src`` folder.

    Returns
    -------
    dict of str to str

    Examples
    --------
    >>> tree_env("/tmp/old/src")["PYTHONPATH"]
    '/tmp/old/src'
    """
    env = pinned_env(PYTHONPATH=str(src))
    env.pop("NUMBA_CACHE_DIR", None)
    return env


def prepare_tree(src: str | Path) -> None:
    """Check that this Python, in :func:`tree_env`, imports ``craniosim`` from ``src``, and
    byte-compile that package (as an installation has it; a start-up is then not a compile).

    Parameters
    ----------
    src : str or Path
        The tree's ``src`` folder.

    Raises
    ------
    CraniosimError
        Where ``craniosim`` comes from elsewhere (or does not import).
    """
    src = Path(src)
    env = tree_env(src)
    probe = subprocess.run([sys.executable, "-c", "import craniosim; print(craniosim.__file__)"], env=env,
                           capture_output=True, text=True)
    if not probe.stdout.strip().startswith(str(src)):
        found = probe.stdout.strip() or (probe.stderr.strip().splitlines() or ["nothing"])[-1]
        raise CraniosimError(f"PYTHONPATH={src} imports craniosim from {found}")
    subprocess.run([sys.executable, "-m", "compileall", "-q", str(src / "craniosim")], env=env, capture_output=True)


def _children_usage() -> tuple[float, int, int]:
    """CPU seconds (user + system), major page faults and blocks read from disk of the
    finished children so far."""
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime, r.ru_majflt, r.ru_inblock


def _idle(seconds: float) -> None:
    """Wait, running nothing (the pause before a warm run: see the module notes)."""
    time.sleep(max(0.0, float(seconds)))


def time_command(argv: list[str], env: dict[str, str] | None = None, cwd: str | None = None) -> dict:
    """Run one command, timing it.

    Parameters
    ----------
    argv : list of str
        The command.
    env : dict, optional
        Its environment (default :func:`pinned_env`).
    cwd : str, optional
        Its working folder.

    Returns
    -------
    dict
        ``wall_s``, ``cpu_s`` (user + system of the child), ``majflt`` (its major page
        faults), ``inblock`` (its blocks read from disk, 512 bytes each), ``rc`` and the
        last line of stderr (``err``).
    """
    (c0, f0, b0), t0 = _children_usage(), time.perf_counter()
    out = subprocess.run(argv, env=env or pinned_env(), cwd=cwd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    c1, f1, b1 = _children_usage()
    err = out.stderr.strip().splitlines()
    return {"wall_s": wall, "cpu_s": c1 - c0, "majflt": f1 - f0, "inblock": b1 - b0, "rc": out.returncode,
            "err": err[-1] if err else ""}


def median_run(walls: list[float]) -> int:
    """Index of the run with the median wall time (of two middle ones, the faster).

    Parameters
    ----------
    walls : list of float
        Wall times (s), one per run.

    Returns
    -------
    int
        The run's index in ``walls``.

    Examples
    --------
    >>> median_run([5.9, 5.2, 6.4]), median_run([5.9, 5.2, 6.4, 5.0])  # 5.9 s; of 5.2 and 5.9 s, 5.2 s
    (0, 1)
    """
    order = np.argsort(np.asarray(walls, dtype=np.float64), kind="stable")
    return int(order[(len(walls) - 1) // 2])


def _succeeded(runs: list[dict], what: str) -> list[dict]:
    """``runs`` unchanged, or a CraniosimError naming the first that failed (a benchmark
    of a command that exits with an error would time the error, not the work)."""
    for r in runs:
        if r["rc"] != 0:
            raise CraniosimError(f"bench: '{what}' failed with exit status {r['rc']}: {r['err']}")
    return runs


def _median_runs(runs: list[dict]) -> dict:
    out = {"wall_s": float(np.median([r["wall_s"] for r in runs])), "cpu_s": float(np.median([r["cpu_s"] for r in runs])),
           "rc": runs[-1]["rc"], "n": len(runs), "err": runs[-1]["err"]}
    for k in ("majflt", "inblock"):
        if all(k in r for r in runs):
            out[k] = float(np.median([r[k] for r in runs]))
    return out


def _interleaved(cases: dict[str, list[str]], repeats: int, env=None) -> dict[str, dict]:
    """Each case ``repeats`` times, interleaved (a, b, a, b, ...); medians per case."""
    runs: dict[str, list[dict]] = {k: [] for k in cases}
    for _ in range(max(1, repeats)):
        for name, argv in cases.items():
            runs[name].append(time_command(argv, env))
    return {k: _median_runs(v) for k, v in runs.items()}


def _craniosim() -> list[str]:
    """The ``craniosim`` console script beside this Python, else ``python -m craniosim``."""
    script = Path(sys.executable).with_name("craniosim")
    return [str(script)] if script.exists() else [sys.executable, "-m", "craniosim"]


def kernel_baseline(repeats: int = 31) -> str | None:
    """The MSC kernel against a one-pass wavefront baseline (``benchmarks/bench_kernel.py
    --floor`` of the checkout, run in its own process: with the consistent law's one pass
    alone, the law's own arithmetic), or None outside a checkout.

    Parameters
    ----------
    repeats : int
        Repeats per lattice (median).

    Returns
    -------
    str or None
        The script's table.
    """
    for up in Path(__file__).resolve().parents:
        script = up / "benchmarks" / "bench_kernel.py"
        if script.exists():
            out = subprocess.run([sys.executable, str(script), "--floor", "--repeats", str(repeats),
                                  "moon", "face", "moon10", "face10"],
                                 env=pinned_env(NUMBA_NUM_THREADS="1"), capture_output=True, text=True)
            return out.stdout.strip() if out.returncode == 0 else f"(bench_kernel.py failed: {out.stderr.strip()[-200:]})"
    return None


def user_benchmark(ct: str | Path | None = None, *, repeats: int = 3, workdir: str | Path | None = None) -> dict:
    """Time what a user waits for (see the module notes).

    Parameters
    ----------
    ct : str or Path, optional
        The CT to build and simulate (default ``vhf_head_ct.nrrd`` beside the checkout,
        else the phantom).
    repeats : int
        Runs per case (medians reported).
    workdir : str or Path, optional
        Scratch folder (default a temporary one, removed afterwards).

    Returns
    -------
    dict
        ``machine``, ``load_before`` / ``load_after`` (1-minute load averages),
        ``startup`` (name -> timing, with ``ratio`` to the numpy import), ``build``
        (timing and stage seconds from the model's summary), ``simulate`` (cold, first
        after warm-up, warm, with and without pictures, and the ratios), ``demo``.
    """
    from .suite import vhf_path

    tmp = Path(workdir) if workdir else Path(tempfile.mkdtemp(prefix="craniosim-bench-"))
    tmp.mkdir(parents=True, exist_ok=True)
    cs = _craniosim()
    # the package's bytecode, as an installation has it (a checkout run with
    # PYTHONDONTWRITEBYTECODE would compile every module at every start)
    subprocess.run([sys.executable, "-m", "compileall", "-q", str(Path(__file__).resolve().parents[1])],
                   env=pinned_env(), capture_output=True)
    ct = str(ct or vhf_path() or "phantom")
    res: dict = {"machine": machine(), "load_before": os.getloadavg(), "ct": ct, "repeats": repeats}
    try:
        model = tmp / "model"
        # build (warm: one untimed run first, so that the CT file and the libraries are in the
        # page cache, as "warm" means in issue 15, then the same command run repeats times);
        # the stages are those of the run with the median wall time, so the remainder row is
        # that run's own start-up and writing
        _succeeded([time_command(cs + ["-q", "build", ct, "--out", str(model), "--overwrite"])], "build")
        runs, infos = [], []
        for _ in range(max(1, repeats)):
            runs.append(time_command(cs + ["-q", "build", ct, "--out", str(model), "--overwrite"]))
            _succeeded(runs[-1:], "build")
            infos.append(json.loads((model / "summary.json").read_text()))
        build = _median_runs(runs)
        info = infos[median_run([r["wall_s"] for r in runs])]
        build["stages_s"] = dict(info.get("timing_s", {}))
        build["segment_s"] = dict(info.get("segmentation", {}).get("timing_s", {}))
        build["skull_in"] = [i.get("surfaces", {}).get("skull_decimated_in", "?") for i in infos]
        res["build"] = build

        # start-up and refused inputs, against the numpy import
        bad_yaml = tmp / "bad.yaml"
        bad_yaml.write_text("moves: [\n")
        unknown = tmp / "unknown_segment.yaml"
        unknown.write_text("name: bad\nmoves:\n  - segment: nosuchbone\n    translate: {posterior: 4}\n")
        nope = str(tmp / "no_such_input")
        cases = {
            "python -c 'import numpy'": [sys.executable, "-c", "import numpy"],
            "craniosim --help": cs + ["--help"],
            "usage error (simulate, no arguments)": cs + ["simulate"],
            "missing model folder": cs + ["simulate", nope, "--preset", "setback", "--out", str(tmp / "o1")],
            "missing CT file": cs + ["build", nope + ".nrrd", "--out", str(tmp / "o2")],
            "bad option (--skin-faces -5)": cs + ["build", "phantom", "--out", str(tmp / "o3"), "--skin-faces", "-5"],
            "unparseable plan file": cs + ["simulate", str(model), "--plan", str(bad_yaml), "--out", str(tmp / "o4")],
            "plan moves an unknown segment": cs + ["simulate", str(model), "--plan", str(unknown), "--out", str(tmp / "o5")],
            "move beyond the sanity bound": cs + ["simulate", str(model), "--preset", "setback", "--amount", "80",
                                                  "--out", str(tmp / "o6")],
        }
        start = _interleaved(cases, max(3, repeats))
        ref = start["python -c 'import numpy'"]
        for name, row in start.items():
            row["ratio"] = row["wall_s"] / ref["wall_s"]
            row["cpu_ratio"] = row["cpu_s"] / ref["cpu_s"]
        res["startup"] = start

        # first simulate: a cold cache (compiles, with the note); then `repeats` cycles of a
        # fresh cache, `craniosim warmup`, the first simulate and a warm one, each into a new
        # folder, and a warm one after a pause as long as the warm-up (see the module notes)
        sim = cs + ["-q", "simulate", str(model), "--preset", "setback"]
        cold_env = pinned_env(NUMBA_CACHE_DIR=str(tmp / "numba_cold"))
        cold = _succeeded([time_command(sim + ["--out", str(tmp / "s_cold"), "--no-pictures"], cold_env)], "simulate")[0]
        cycle = {"first": ["--no-pictures"], "no_pictures": ["--no-pictures"]}
        runs: dict[str, list[dict]] = {k: [] for k in ["warmup", *cycle, "after_pause"]}
        for i in range(max(1, repeats)):
            fresh_env = pinned_env(NUMBA_CACHE_DIR=str(tmp / f"numba_fresh{i}"))
            runs["warmup"] += _succeeded([time_command(cs + ["-q", "warmup"], fresh_env)], "warmup")
            for name, extra in cycle.items():
                runs[name] += _succeeded([time_command(sim + ["--out", str(tmp / f"s_{name}{i}"), *extra], fresh_env)],
                                         f"simulate ({name})")
            _idle(runs["warmup"][-1]["wall_s"])
            runs["after_pause"] += _succeeded([time_command(sim + ["--out", str(tmp / f"s_after_pause{i}"), "--no-pictures"],
                                                            fresh_env)], "simulate (after a pause)")
        # with pictures against without, both warm as issue 15 means it: one untimed run with
        # pictures (the rendering libraries, which no run of the cycles loads, back in the page
        # cache after the pauses), then the two interleaved, each right after a run
        _succeeded([time_command(sim + ["--out", str(tmp / "s_pictures_untimed")], fresh_env)], "simulate (pictures)")
        pair = {"beside": ["--no-pictures"], "pictures": []}
        writes: dict[str, list[float]] = {k: [] for k in pair}
        runs.update({k: [] for k in pair})
        for i in range(max(1, repeats)):
            for name, extra in pair.items():
                folder = tmp / f"s_{name}{i}"
                runs[name] += _succeeded([time_command(sim + ["--out", str(folder), *extra], fresh_env)],
                                         f"simulate ({name})")
                writes[name].append(json.loads((folder / "summary.json").read_text())["timing_s"]["write_outputs"])
        both = {k: _median_runs(v) for k, v in runs.items()}
        first, paused, beside = both["first"], both["after_pause"], both["beside"]
        res["simulate"] = {
            "cold_cache": cold, "warmup": both["warmup"], "first_after_warmup": first,
            "warm": both["no_pictures"], "warm_after_pause": paused, "pictures": both["pictures"],
            "no_pictures_beside": beside,
            "first_over_warm": first["wall_s"] / paused["wall_s"],
            "first_over_warm_cpu": first["cpu_s"] / paused["cpu_s"],
            "first_over_hot": first["wall_s"] / both["no_pictures"]["wall_s"],
            "first_over_hot_cpu": first["cpu_s"] / both["no_pictures"]["cpu_s"],
            "pictures_over_none": both["pictures"]["wall_s"] / beside["wall_s"],
            "pictures_over_none_cpu": both["pictures"]["cpu_s"] / beside["cpu_s"],
            "write_outputs_s": {"no_pictures": float(np.median(writes["beside"])),
                                "pictures": float(np.median(writes["pictures"]))},
        }
        res["demo"] = _median_runs(_succeeded([time_command(cs + ["-q", "demo", "--out", str(tmp / "demo"), "--overwrite"],
                                                            fresh_env) for _ in range(max(1, repeats))], "demo"))
    finally:
        res["load_after"] = os.getloadavg()
        if not workdir:
            shutil.rmtree(tmp, ignore_errors=True)
    return res


def _load(values) -> str:
    return " ".join(f"{x:.2f}" for x in values)


def format_user(res: dict) -> str:
    """:func:`user_benchmark` results as one plain-text table.

    Parameters
    ----------
    res : dict
        As :func:`user_benchmark` returns it.

    Returns
    -------
    str
        One row per case: median wall and CPU seconds and the ratio to its reference,
        with the machine and the load averages.
    """
    lines = [f"machine: {res['machine']}",
             f"load average (1, 5, 15 min) before: {_load(res['load_before'])}; after: {_load(res['load_after'])}",
             f"BLAS/OpenMP threads pinned to 1; medians of {res['repeats']} runs (start-up: "
             f"{max(3, res['repeats'])}), each a fresh process; CT: {Path(res['ct']).name}"]
    head = f"{'what':<44}{'wall s':>8}{'cpu s':>8}  {'ratio (wall / cpu)':<20}{'against':<28}"
    lines += [head, "-" * len(head)]

    def row(name, r, ratio="", against=""):
        lines.append(f"{name[:43]:<44}{r['wall_s']:>8.2f}{r['cpu_s']:>8.2f}  {ratio:<20}{against:<28}")

    start = res["startup"]
    for name, r in start.items():
        rc = "" if r["rc"] in (0, 2) else f" (exit {r['rc']})"
        ratio = "" if name.startswith("python") else f"{r['ratio']:.2f}x / {r['cpu_ratio']:.2f}x"
        row(name + rc, r, ratio, "" if name.startswith("python") else "numpy import")
    s = res["simulate"]
    row("simulate, cold numba cache (compiles)", s["cold_cache"])
    row("craniosim warmup (make's install step)", s["warmup"])
    paused = s.get("warm_after_pause")
    row(f"simulate, first after warmup ({s['first_after_warmup']['n']} caches)", s["first_after_warmup"],
        f"{s['first_over_warm']:.2f}x / {s['first_over_warm_cpu']:.2f}x",
        "warm, after the same pause" if paused else "warm simulate")
    if paused:
        row("simulate --no-pictures, warm, after a pause", paused, "", "idle as long as the warm-up")
        lines.append(f"{'  first run against a warm one right after a run':<60}{s['first_over_hot']:.2f}x / "
                     f"{s['first_over_hot_cpu']:.2f}x")
    row("simulate --no-pictures, warm", s["warm"])
    reads = [(name, s[key]) for name, key in (("first", "first_after_warmup"), ("after a pause", "warm_after_pause"),
                                               ("right after a run", "warm")) if "inblock" in s.get(key, {})]
    if reads:
        lines.append("  read from disk (512-byte blocks / major page faults, medians): "
                     + ", ".join(f"{n} {r['inblock']:.0f} / {r['majflt']:.0f}" for n, r in reads))
    beside = s.get("no_pictures_beside", s["warm"])
    if "no_pictures_beside" in s:
        row("simulate --no-pictures, beside pictures", beside, "", "interleaved with the next")
    row("simulate with pictures, warm", s["pictures"],
        f"{s['pictures_over_none']:.2f}x / {s['pictures_over_none_cpu']:.2f}x", "--no-pictures")
    reads = [(n, r) for n, r in (("with pictures", s["pictures"]), ("without", beside)) if "inblock" in r]
    if "no_pictures_beside" in s and len(reads) == 2:
        lines.append("  read from disk (512-byte blocks / major page faults, medians): "
                     + ", ".join(f"{n} {r['inblock']:.0f} / {r['majflt']:.0f}" for n, r in reads))
    w = s["write_outputs_s"]
    if w.get("pictures") is not None and w.get("no_pictures") is not None:
        lines.append(f"{'  of which pictures (write_outputs difference)':<44}{pictures_s(res):>8.2f}")
    row("demo, warm", res["demo"])
    b = res["build"]
    row(f"build {Path(res['ct']).name}, warm", b)
    st, sg = b.get("stages_s", {}), b.get("segment_s", {})
    for key, label in BUILD_STAGES:
        if key in st:
            lines.append(f"{'  ' + label:<44}{st[key]:>8.2f}")
        if key == "segment":
            for k in ("head", "bone", "mandible"):
                if k in sg:
                    lines.append(f"{'    ' + k:<44}{sg[k]:>8.2f}")
    lines.append(f"{'  start-up and writing model.vtu/.npz':<44}{build_remainder_s(b):>8.2f}")
    if b.get("skull_in"):  # where each timed build decimated the skull (surface.extract_surfaces)
        lines.append("  skull decimated in: " + ", ".join(f"{k} {b['skull_in'].count(k)}" for k in sorted(set(b["skull_in"])))
                     + f" of {len(b['skull_in'])} builds")
    return "\n".join(lines)


#: The build's stages as ``summary.json`` times them (``timing_s`` key, label), in order.
BUILD_STAGES = (("load", "load CT"), ("segment", "segment"), ("surfaces", "surfaces (contour, decimate, smooth)"),
                ("cephalometry", "cephalometry (landmarks, mid-sagittal plane)"), ("tissue", "tissue model"))


def build_remainder_s(build: dict) -> float:
    """What a ``build`` spends outside its timed stages (:data:`BUILD_STAGES`): the
    process's start-up and writing the model (s).

    Parameters
    ----------
    build : dict
        :func:`user_benchmark`'s ``build`` entry (``wall_s`` and ``stages_s``).

    Returns
    -------
    float
        The wall time less every stage's time.

    Examples
    --------
    >>> st = {"load": 0.35, "segment": 1.47, "surfaces": 1.84, "cephalometry": 1.2, "tissue": 0.3, "total": 4.81}
    >>> round(build_remainder_s({"wall_s": 5.6, "stages_s": st}), 2)
    0.44
    """
    st = build.get("stages_s", {})
    return float(build["wall_s"]) - sum(float(st.get(k, 0.0)) for k, _ in BUILD_STAGES)


def pictures_s(res: dict) -> float:
    """The pictures' own time in a ``simulate``: the median ``write_outputs`` time with
    pictures less the median without (s). The pictures are drawn in a child process
    (:class:`craniosim.report.PictureWorker`) started before the solve, so this is
    what the user waits for them: the child's set-up (imports, window, shaders) runs while
    the model loads and solves, its drawing while the meshes are written.

    Parameters
    ----------
    res : dict
        As :func:`user_benchmark` returns it.

    Returns
    -------
    float

    Examples
    --------
    >>> pictures_s({"simulate": {"write_outputs_s": {"pictures": 0.9, "no_pictures": 0.2}}})
    0.7
    """
    w = res["simulate"]["write_outputs_s"]
    return round(float(w["pictures"]) - float(w["no_pictures"]), 12)


def kernel_ratios(text: str | None, law: str | None = None) -> dict[str, float]:
    """MSC ``solve()`` over the one-pass baseline per lattice, from the table of
    :func:`kernel_baseline` (the default law's column).

    Parameters
    ----------
    text : str or None
        The table printed by ``benchmarks/bench_kernel.py``.
    law : str, optional
        The MSC law (default :data:`craniosim.msc.DEFAULT_LAW`).

    Returns
    -------
    dict of str to float
        Lattice -> time ratio (empty when the table has no such columns).

    Examples
    --------
    >>> cols = ["baseline", "new paper", "new consistent", "new paper/base", "new consistent/base"]
    >>> head = f"{'lattice':<9} {'nodes':>7} {'springs':>8} " + " ".join(f"{c[:13]:>13}" for c in cols)
    >>> row = f"{'face':<9} {7884:>7} {19758:>8} " + " ".join(f"{v:>13.3f}" for v in (0.3, 1.0, 1.2, 3.333, 4.0))
    >>> {k: round(v, 3) for k, v in kernel_ratios(head + "\\n" + row, "consistent").items()}
    {'face': 4.0}
    """
    if law is None:
        law = kernel_law()
    names, rows, width = _kernel_table(text)
    key = f"new {law}"[:width - 1]
    if "baseline" not in names or key not in names:
        return {}
    b, k = names.index("baseline"), names.index(key)  # the first "new <law>": its time (ms), not a cut ratio's name
    return {lat: vals[k] / vals[b] for lat, vals in rows if vals[b] > 0}


def kernel_floor(text: str | None) -> dict[str, float]:
    """The consistent law's one pass alone (no limit checks, no sweeps, no bookkeeping)
    over the one-pass baseline per lattice: ``benchmarks/bench_kernel.py --floor``'s
    ``seq/base`` column (the pass reading each spring's constants from the visiting
    sequence, as the kernel does), else its ``floor/base`` (the rigidities read per
    half-edge); empty without either.

    Parameters
    ----------
    text : str or None
        The table printed by ``benchmarks/bench_kernel.py --floor``.

    Returns
    -------
    dict of str to float
        Lattice -> ratio.

    Examples
    --------
    >>> cols = ["baseline", "new consistent", "law floor", "floor/base"]
    >>> head = f"{'lattice':<9} {'nodes':>7} {'springs':>8} " + " ".join(f"{c[:13]:>13}" for c in cols)
    >>> row = f"{'face':<9} {7884:>7} {19758:>8} " + " ".join(f"{v:>13.3f}" for v in (0.3, 0.45, 0.36, 1.2))
    >>> kernel_floor(head + "\\n" + row)
    {'face': 1.2}
    """
    names, rows, _ = _kernel_table(text)
    col = next((c for c in ("seq/base", "floor/base") if c in names), None)
    if col is None:
        return {}
    f = names.index(col)
    return {lat: vals[f] for lat, vals in rows}


def _kernel_table(text: str | None) -> tuple[list[str], list[tuple[str, list[float]]], int]:
    """``benchmarks/bench_kernel.py``'s table: the column names after lattice, nodes and
    springs (cut to the column width, as printed), each lattice's values, the column width."""
    if not text:
        return [], [], 0
    lines = text.splitlines()
    head = next((ln for ln in lines if ln.startswith("lattice")), None)
    rows = [ln.split() for ln in lines]
    rows = [p for p in rows if len(p) > 3 and p[1].isdigit() and p[2].isdigit()]
    if head is None or not rows:
        return [], [], 0
    # the script's columns: 27 characters of lattice, nodes, springs; then n columns of a
    # fixed width (the names cut to it, right-aligned) joined by a space each
    start, n = 27, len(rows[0]) - 3
    width = (len(head.rstrip()) - start + 1) // n  # the column's width and its space
    if width < 2:
        return [], [], 0
    names = [head[start + c * width:start + (c + 1) * width].strip() for c in range(n)]
    out = []
    for parts in rows:
        if len(parts) >= 3 + len(names):
            try:
                out.append((parts[0], [float(x) for x in parts[3:3 + len(names)]]))
            except ValueError:
                continue
    return names, out, width


def kernel_law() -> str:
    """The MSC law :func:`kernel_ratios` reads by default.

    Returns
    -------
    str
        :data:`craniosim.msc.DEFAULT_LAW` (the law ``solve()`` uses unless told).

    Examples
    --------
    >>> kernel_law()
    'consistent'
    """
    from ..msc import DEFAULT_LAW

    return DEFAULT_LAW


#: The commit whose timings issue 15 reports (the last before the work on the issues began,
#: 2026-12-14), and its figures for that code: case -> (seconds, target in seconds or None
#: where the issue's target is a ratio). ``benchmarks/then_and_now.py`` runs both trees.
ISSUE_FILED = "0fb1573"
ISSUE_FIGURES = {
    "help": (0.86, None),
    "build": (8.55, 5.0),
    "simulate": (4.96, None),
    "no-pictures": (1.84, None),
    "demo": (10.3, 5.0),
}


#: Issue 15's targets: key -> (what, target, unit). Ratios are "x" (the measured value over
#: the row's reference, at most the target), times "s" (at most the target).
TARGETS = {
    "startup": ("craniosim --help and every refused input / python -c 'import numpy'", 2.0, "x"),
    "first_run": ("first simulate after craniosim warmup / a warm one", 1.10, "x"),
    "pictures_s": ("the whole picture set of a vhf simulate", 1.0, "s"),
    "pictures_ratio": ("simulate with pictures / --no-pictures", 1.5, "x"),
    "demo": ("craniosim demo, warm", 5.0, "s"),
    "build": ("craniosim build vhf, warm", 5.0, "s"),
    "kernel": ("MSC solve() / the one-pass wavefront baseline", 1.3, "x"),
    "reference": ("FEM and mass-spring timings, slowest / fastest run (CPU)", 1.5, "x"),
    # the seconds targets as ratios to the issue's figures (issue_targets)
    "demo_then": ("craniosim demo / the issue's code, alternately", ISSUE_FIGURES["demo"][1] / ISSUE_FIGURES["demo"][0], "x"),
    "build_then": ("craniosim build vhf / the issue's code, alternately",
                   ISSUE_FIGURES["build"][1] / ISSUE_FIGURES["build"][0], "x"),
}

def then_and_now(ct: str | Path | None = None, repeats: int = 3, cases: tuple[str, ...] = ("build", "demo")) -> dict | None:
    """``benchmarks/then_and_now.py`` of the checkout, run in its own process: ``cases`` run
    by the code of :data:`ISSUE_FILED` and by this tree, alternately, ``repeats`` times
    each; or None outside a checkout.

    Parameters
    ----------
    ct : str or Path, optional
        The CT the build cases read (default the script's: vhf beside the checkout).
    repeats : int
        Timed runs per case and tree (medians).
    cases : tuple of str
        Keys of :data:`ISSUE_FIGURES`.

    Returns
    -------
    dict or None
        The script's JSON (``rows``: case -> ``then_s, now_s, ratio, cpu_ratio, ...``)
        with its printed ``table``, or ``{"error": ...}`` when it failed (a checkout
        without the commit in its history, say).
    """
    for up in Path(__file__).resolve().parents:
        script = up / "benchmarks" / "then_and_now.py"
        if script.exists():
            with tempfile.TemporaryDirectory(prefix="craniosim-then-") as tmp:
                js = Path(tmp) / "then.json"
                argv = [sys.executable, str(script), "--repeats", str(repeats), "--json", str(js)]
                argv += [a for c in cases for a in ("--case", c)] + (["--ct", str(ct)] if ct else [])
                out = subprocess.run(argv, env=pinned_env(), capture_output=True, text=True)
                if out.returncode or not js.exists():
                    err = (out.stderr.strip().splitlines() or ["no output"])[-1]
                    return {"error": f"benchmarks/then_and_now.py failed: {err[-200:]}"}
                return {**json.loads(js.read_text()), "table": out.stdout.strip()}
    return None


def issue_targets(user: dict | None = None, kernel: str | None = None, suite: list[dict] | None = None,
                  then: dict | None = None) -> list[dict]:
    """Issue 15's rows measured in one ``craniosim bench`` run, against their targets.

    Parameters
    ----------
    user : dict, optional
        :func:`user_benchmark` results.
    kernel : str, optional
        :func:`kernel_baseline`'s table.
    suite : list of dict, optional
        :func:`craniosim.bench.suite.benchmark_suite` rows (with ``<m>_spread``).
    then : dict, optional
        :func:`then_and_now`'s result: the ``demo`` and ``build`` targets in seconds as
        ratios to the issue's own figures (``demo_then``, ``build_then``: a machine k times
        slower than the issue's makes the target k times longer, and the ratio now / then
        of one run meets it exactly when it is at most target / the issue's figure).

    Returns
    -------
    list of dict
        ``what``, ``measured`` (the number), ``unit`` (``x`` or ``s``), ``target``,
        ``met`` and ``detail`` (the worst case or the cases), for what was measured.
    """
    rows = []

    def add(key: str, value: float, detail: str = "", what: str | None = None) -> None:
        name, target, unit = TARGETS[key]
        rows.append({"what": what or name, "measured": float(value), "unit": unit, "target": target,
                     "met": bool(value <= target), "detail": detail})  # NaN (not measured): not met

    if user:
        start = {k: v for k, v in user["startup"].items() if not k.startswith("python")}
        for name, r in start.items():
            add("startup", r["ratio"], f"cpu {r['cpu_ratio']:.2f}x; {r['wall_s']:.2f} s",
                what=f"{name} / import numpy")
        s = user["simulate"]
        paused = s.get("warm_after_pause")
        add("first_run", s["first_over_warm"], f"{s['first_after_warmup']['wall_s']:.2f} vs "
            f"{(paused or s['warm'])['wall_s']:.2f} s" + (f" (warm after the same pause; right after a run "
                                                           f"{s['warm']['wall_s']:.2f} s, {s['first_over_hot']:.2f}x)"
                                                           if paused else ""))
        add("pictures_s", pictures_s(user), "write_outputs with pictures less without (medians)")
        add("pictures_ratio", s["pictures_over_none"],
            f"{s['pictures']['wall_s']:.2f} vs {s.get('no_pictures_beside', s['warm'])['wall_s']:.2f} s, interleaved; "
            f"cpu {s['pictures_over_none_cpu']:.2f}x")
        add("demo", user["demo"]["wall_s"], f"cpu {user['demo']['cpu_s']:.2f} s")
        add("build", user["build"]["wall_s"], f"{Path(user['ct']).name}; cpu {user['build']['cpu_s']:.2f} s")
    ratios = kernel_ratios(kernel)
    if ratios:
        worst = max(ratios, key=ratios.get)
        law = kernel_law()
        floor = kernel_floor(kernel)
        add("kernel", ratios[worst], f"worst {worst}; law {law!r}, range {min(ratios.values()):.2f}-{ratios[worst]:.2f}x "
            f"over {len(ratios)} lattices: " + ", ".join(f"{k} {v:.2f}x" for k, v in ratios.items())
            + ("; the law's one pass alone (no checks, sweeps, bookkeeping): " + ", ".join(f"{k} {v:.2f}x" for k, v in floor.items())
               if floor else ""))
    if suite:
        # judged on the CPU time of each run (the solver's own work; see benchmark_suite):
        # a run kept off the cores by other programs counts in the wall-clock spread only
        refs = ("fem", "mss", "mss_shear")
        spreads = {f"{r['model']} {m}": r.get(f"{m}_cpu_spread", r[f"{m}_spread"]) for r in suite for m in refs
                   if f"{m}_spread" in r}
        wall = {f"{r['model']} {m}": r[f"{m}_spread"] for r in suite for m in refs if f"{m}_spread" in r}
        runs = suite[0].get("repeats", 1)
        if spreads and runs >= 2:
            worst = max(spreads, key=spreads.get)
            add("reference", spreads[worst], f"worst: {worst}; medians of {runs}, BLAS pinned; wall clock "
                f"{min(wall.values()):.2f}-{max(wall.values()):.2f}x")
        elif spreads:  # one run has no spread
            add("reference", float("nan"), "one run: measure with --runs 2 or more")
    if then and then.get("issue"):
        for name, r in then.get("rows", {}).items():
            if f"{name}_then" in TARGETS and "target_ratio" in r:  # the issue's input (its build: vhf)
                issue_s, target_s = ISSUE_FIGURES[name]
                add(f"{name}_then", r["ratio"], f"{r['now_s']:.2f} vs {r['then_s']:.2f} s for {then['then']} "
                    f"(the issue's {issue_s} s, target {target_s} s); cpu {r['cpu_ratio']:.2f}x; "
                    f"medians of {then['repeats']}")
    return rows


def format_targets(rows: list[dict]) -> str:
    """:func:`issue_targets` rows as one plain-text table, with the machine and the load.

    Parameters
    ----------
    rows : list of dict
        As :func:`issue_targets` returns them.

    Returns
    -------
    str

    Examples
    --------
    >>> print(format_targets([{"what": "demo", "measured": 4.2, "unit": "s", "target": 5.0, "met": True,
    ...                        "detail": ""}]).splitlines()[-1])
    demo                                                        4.20 s   <= 5.00 s  met
    """
    lines = [f"machine: {machine()}; load average {_load(os.getloadavg())}",
             f"{'what':<56}{'measured':>10}  {'target':>10}  {'':<8}detail",
             "-" * 110]
    for r in rows:
        u = r["unit"]
        lines.append(f"{r['what'][:55]:<56}{r['measured']:>8.2f} {u}  {'<= ' + format(r['target'], '.2f') + ' ' + u:>10}  "
                     f"{'met' if r['met'] else 'NOT met':<8}{r['detail']}".rstrip())
    return "\n".join(lines)
