"""The user-facing benchmark's machinery: pinned threads, timed commands, the table (no timings asserted)."""

from __future__ import annotations

import sys

from craniosim.bench.user import (PINNED_THREADS, TARGETS, format_targets, format_user, issue_targets, pinned_env,
                                  time_command)


def test_children_run_with_pinned_blas_threads():
    env = pinned_env()
    assert all(env[k] == "1" for k in PINNED_THREADS)
    r = time_command([sys.executable, "-c", "import os, sys; sys.exit(int(os.environ['OPENBLAS_NUM_THREADS']) + 1)"], env)
    assert r["rc"] == 2 and r["wall_s"] > 0 and r["cpu_s"] >= 0


def _user_results() -> dict:
    t = {"wall_s": 1.0, "cpu_s": 0.5, "rc": 0, "n": 3, "err": ""}
    start = {"python -c 'import numpy'": dict(t, ratio=1.0, cpu_ratio=1.0),
             "craniosim --help": dict(t, wall_s=1.5, ratio=1.5, cpu_ratio=1.2)}
    res = {"machine": "Some CPU, 2 logical cores, Python 3.11", "load_before": (1.0, 2.0, 3.0), "load_after": (1.5, 2.0, 3.0),
           "ct": "/data/vhf_head_ct.nrrd", "repeats": 3, "startup": start,
           "simulate": {"cold_cache": t, "warmup": t, "first_after_warmup": t, "warm": t, "pictures": dict(t, wall_s=1.4),
                        "first_over_warm": 1.03, "first_over_warm_cpu": 1.01, "pictures_over_none": 1.4,
                        "pictures_over_none_cpu": 1.3, "write_outputs_s": {"pictures": 0.9, "no_pictures": 0.2}},
           "demo": t, "build": dict(t, stages_s={"load": 0.2, "segment": 2.0, "surfaces": 1.5, "tissue": 0.3},
                                    segment_s={"head": 1.0, "bone": 0.3, "mandible": 0.7},
                                    skull_in=["child", "skin's child", "child"])}
    return res


def test_table_names_machine_load_and_every_ratio():
    res = _user_results()
    text = format_user(res)
    assert "Some CPU" in text and "before: 1.00 2.00 3.00" in text
    for fragment in ("1.50x / 1.20x", "1.03x / 1.01x", "1.40x / 1.30x", "numpy import", "--no-pictures",
                     "build vhf_head_ct.nrrd", "mandible", "of which pictures",
                     "skull decimated in: child 2, skin's child 1 of 3 builds"):
        assert fragment in text, fragment


def test_children_use_bytecode_caches(monkeypatch):
    monkeypatch.setenv("PYTHONDONTWRITEBYTECODE", "1")
    assert "PYTHONDONTWRITEBYTECODE" not in pinned_env()


def test_issue_table_has_every_row_of_the_issue_with_its_target():
    """One row per refused input and one per other line of issue 15's table, each judged against its target."""
    from craniosim.msc import DEFAULT_LAW

    cols = ["baseline", "new paper", f"new {DEFAULT_LAW}", "new paper/base", f"new {DEFAULT_LAW}/base"]
    head = f"{'lattice':<9} {'nodes':>7} {'springs':>8} " + " ".join(f"{c[:13]:>13}" for c in cols)
    row = lambda name, vals: f"{name:<9} {7884:>7} {19758:>8} " + " ".join(f"{v:>13.3f}" for v in vals)  # noqa: E731
    kernel = "\n".join(["CPU: x", head, "-" * len(head), row("moon", (0.2, 0.5, 0.24, 2.5, 1.2)),
                        row("face", (0.3, 0.9, 0.6, 3.0, 2.0)), "load average after: 1 1 1"])
    suite = [{"model": "vhf", "repeats": 3, "fem_spread": 1.1, "mss_spread": 1.8, "msc_spread": 9.0}]
    then = {"issue": True, "then": "0fb1573", "repeats": 3,
            "rows": {"build": {"ratio": 0.514, "now_s": 4.87, "then_s": 9.46, "cpu_ratio": 0.78, "target_ratio": 0.585},
                     "demo": {"ratio": 0.50, "now_s": 4.7, "then_s": 9.4, "cpu_ratio": 0.69, "target_ratio": 0.485}}}
    rows = issue_targets(_user_results(), kernel, suite, then)
    by = {r["what"]: r for r in rows}
    assert {r["target"] for r in rows} == {v[1] for v in TARGETS.values()}
    # the seconds targets on the issue's figures as ratios: 5 / 8.55 and 5 / 10.3
    b, d = by[TARGETS["build_then"][0]], by[TARGETS["demo_then"][0]]
    assert b["measured"] == 0.514 and b["target"] == 5.0 / 8.55 and b["met"] and "4.87 vs 9.46 s for 0fb1573" in b["detail"]
    assert d["measured"] == 0.50 and d["target"] == 5.0 / 10.3 and not d["met"]  # 0.50 > 0.485
    assert len(issue_targets(None, None, None, dict(then, issue=False))) == 0  # another tree of then: no target
    other_ct = dict(then, rows={"build": {k: v for k, v in then["rows"]["build"].items() if k != "target_ratio"}})
    assert issue_targets(None, None, None, other_ct) == []  # a build of another CT than the issue's vhf
    assert by["craniosim --help / import numpy"]["met"] is True  # 1.5x against 2x
    pics = by[TARGETS["pictures_s"][0]]
    assert abs(pics["measured"] - 0.7) < 1e-9 and pics["met"]
    assert by[TARGETS["pictures_ratio"][0]]["measured"] == 1.4
    k = by[TARGETS["kernel"][0]]
    assert abs(k["measured"] - 2.0) < 1e-9 and not k["met"] and "moon 1.20x" in k["detail"]  # the worst lattice
    ref = by[TARGETS["reference"][0]]
    assert ref["measured"] == 1.8 and not ref["met"] and "vhf mss" in ref["detail"]  # MSC is not a reference
    text = format_targets(rows)
    assert "load average" in text and "NOT met " in text and "<= 2.00 x" in text
    one = issue_targets(None, None, [dict(suite[0], repeats=1)])  # one run has no spread to judge
    assert len(one) == 1 and not one[0]["met"] and "--runs" in one[0]["detail"]
    # with CPU times the CPU spread is judged (a run kept off the cores is slower by the wall clock only)
    cpu = issue_targets(None, None, [dict(suite[0], fem_cpu_spread=1.05, mss_cpu_spread=1.2, msc_cpu_spread=5.0)])
    assert len(cpu) == 1 and cpu[0]["measured"] == 1.2 and cpu[0]["met"]
    assert "vhf mss" in cpu[0]["detail"] and "wall clock 1.10-1.80x" in cpu[0]["detail"]


def test_first_run_is_measured_in_fresh_cache_cycles_into_new_folders(monkeypatch, tmp_path):
    """Each cycle: a new numba cache folder, ``craniosim warmup`` into it, then the first and
    the warm simulations, an idle pause as long as the warm-up and one more warm run, every
    one into a folder of its own (none with --overwrite); the first run is judged against
    the warm run after the pause, the ratio of the medians over the cycles. Then pictures
    against none: one untimed run with pictures, then the two interleaved."""
    import json
    from pathlib import Path

    from craniosim.bench import user

    calls = []
    # wall seconds by output folder: per cycle first, warm, after a pause; then the pair
    walls = {"s_first": [1.3, 1.25, 1.2], "s_no_pictures": [1.0, 1.1, 1.0], "s_after_pause": [1.5, 1.1, 1.0],
             "s_pictures_untimed": [9.0], "s_beside": [0.9, 0.95, 0.92], "s_pictures": [1.4, 1.6, 1.3]}
    pauses = []

    def fake(argv, env=None, cwd=None):
        calls.append((list(argv), (env or {}).get("NUMBA_CACHE_DIR")))
        wall = 1.0
        if "--out" in argv and ("build" in argv or "simulate" in argv) and "no_such_input" not in " ".join(argv):
            out = Path(argv[argv.index("--out") + 1])
            out.mkdir(parents=True, exist_ok=True)
            key = out.name.rstrip("0123456789")
            pics = key in ("s_pictures", "s_pictures_untimed")
            (out / "summary.json").write_text(json.dumps({"timing_s": {"write_outputs": 0.5 if pics else 0.1}}))
            if key in walls:
                wall = walls[key].pop(0)
        if argv[-1] == "warmup":
            wall = 70.0 + len(pauses)
        return {"wall_s": wall, "cpu_s": wall, "majflt": 0, "inblock": 8, "rc": 0, "err": ""}

    monkeypatch.setattr(user, "time_command", fake)
    monkeypatch.setattr(user, "_idle", lambda s: (pauses.append(s), calls.append((["pause"], None))))
    monkeypatch.setattr(user.subprocess, "run", lambda *a, **k: None)  # no compileall
    res = user.user_benchmark("phantom", repeats=3, workdir=tmp_path)
    assert all(not v for v in walls.values())  # every case ran as often as it should
    sims = [(a, c) for a, c in calls if "simulate" in a and "--preset" in a and "--amount" not in a
            and "no_such_input" not in " ".join(a)]
    warmups = [c for a, c in calls if a[-1] == "warmup"]
    assert len(warmups) == 3 and len(set(warmups)) == 3 and all(warmups)
    timed = [(a, c) for a, c in sims if "s_cold" not in a[a.index("--out") + 1]]
    assert len(timed) == 3 * 3 + 1 + 6 and all("--overwrite" not in a for a, _ in timed)
    assert len({a[a.index("--out") + 1] for a, _ in timed}) == len(timed)  # a new folder each
    assert pauses == [70.0, 71.0, 72.0]  # each cycle idles as long as its own warm-up took
    for i, cache in enumerate(warmups):  # each cycle's three runs use its fresh cache, after its warm-up
        cyc = timed[3 * i: 3 * i + 3]
        assert all(c == cache for _, c in cyc) and all("--no-pictures" in a for a, _ in cyc)
        assert calls.index((cyc[0][0], cache)) > calls.index(([*user._craniosim(), "-q", "warmup"], cache))
        # the last run of the cycle comes after the pause, the others before it
        pause_at = [j for j, (a, _) in enumerate(calls) if a == ["pause"]][i]
        assert calls.index((cyc[1][0], cache)) < pause_at < calls.index((cyc[2][0], cache))
    # after the cycles: one untimed run with pictures, then without / with, interleaved
    pair = [a[a.index("--out") + 1].rsplit("/", 1)[-1] for a, _ in timed[9:]]
    assert pair == ["s_pictures_untimed", "s_beside0", "s_pictures0", "s_beside1", "s_pictures1", "s_beside2",
                    "s_pictures2"]
    assert ["--no-pictures" in a for a, _ in timed[9:]] == [False, True, False, True, False, True, False]
    s = res["simulate"]
    assert s["first_after_warmup"]["wall_s"] == 1.25 and s["warm"]["wall_s"] == 1.0
    assert s["warm_after_pause"]["wall_s"] == 1.1 and s["first_after_warmup"]["inblock"] == 8
    assert abs(s["first_over_warm"] - 1.25 / 1.1) < 1e-12 and abs(s["first_over_hot"] - 1.25) < 1e-12
    # the untimed run's 9 s is not in the medians; pictures against the runs beside them
    assert s["pictures"]["wall_s"] == 1.4 and s["no_pictures_beside"]["wall_s"] == 0.92
    assert abs(s["pictures_over_none"] - 1.4 / 0.92) < 1e-12
    assert s["write_outputs_s"] == {"no_pictures": 0.1, "pictures": 0.5} and abs(user.pictures_s(res) - 0.4) < 1e-12
    assert s["first_after_warmup"]["n"] == 3
    table = user.format_user(res)
    assert "warm, after the same pause" in table and "after a pause" in table and "read from disk" in table
    assert "simulate --no-pictures, beside pictures" in table and "1.52x / 1.52x" in table


def test_build_rows_time_cephalometry_and_leave_only_start_up_and_writing_as_the_remainder():
    """The build's stages in summary.json's order, cephalometry among them, and the last row
    is the wall time less every timed stage (not a remainder that hides a stage)."""
    from craniosim.bench.user import BUILD_STAGES, build_remainder_s

    res = _user_results()
    st = {"load": 0.35, "segment": 1.47, "surfaces": 1.84, "cephalometry": 1.25, "tissue": 0.30, "total": 4.86}
    res["build"] = dict(res["build"], wall_s=5.60, cpu_s=6.1, stages_s=st)
    assert [k for k, _ in BUILD_STAGES] == ["load", "segment", "surfaces", "cephalometry", "tissue"]
    rest = build_remainder_s(res["build"])
    assert abs(rest - (5.60 - 0.35 - 1.47 - 1.84 - 1.25 - 0.30)) < 1e-12  # "total" is not a stage
    lines = format_user(res).splitlines()
    ceph = next(ln for ln in lines if ln.strip().startswith("cephalometry (landmarks, mid-sagittal plane)"))
    assert ceph.split()[-1] == "1.25"
    tail = next(ln for ln in lines if ln.strip().startswith("start-up and writing model.vtu/.npz"))
    assert tail.split()[-1] == f"{rest:.2f}" == "0.39"
    order = [next(i for i, ln in enumerate(lines) if ln.strip().startswith(label)) for _, label in BUILD_STAGES]
    assert order == sorted(order) and order[-1] < len(lines) - 1
    # a summary without the stage (older models): no row, and the remainder keeps what it holds
    res["build"]["stages_s"] = {k: v for k, v in st.items() if k != "cephalometry"}
    text = format_user(res)
    tail = next(ln for ln in text.splitlines() if ln.strip().startswith("start-up and writing model.vtu/.npz"))
    assert "cephalometry" not in text and tail.split()[-1] == f"{rest + 1.25:.2f}"


def _script_table(rows: dict[str, tuple[float, ...]], floor: dict[str, float] | None = None) -> str:
    """A table as ``benchmarks/bench_kernel.py`` prints it (its columns and widths; with
    ``floor``, lattice -> ``law floor`` ms, as ``--floor`` adds them)."""
    keys = ["new paper", "new consistent", "new set"]
    cols = ["baseline"] + keys + [f"{k}/base" for k in keys] + (["law floor", "floor/base"] if floor else [])
    head = f"{'lattice':<9} {'nodes':>7} {'springs':>8} " + " ".join(f"{c[:14]:>14}" for c in cols)
    body = []
    for name, (base, paper, cons, set_) in rows.items():
        vals = [base, paper, cons, set_, paper / base, cons / base, set_ / base]
        if floor:
            vals += [floor[name], floor[name] / base]
        body.append(f"{name:<9} {3198:>7} {9588:>8} " + " ".join(f"{v:>14.3f}" for v in vals))
    return "\n".join(["CPU: x  cores: 2  load average: 1 1 1  python 3.11", "threads pinned to 1", head, "-" * len(head),
                      *body, "load average after: 1 1 1"])


def test_issue_table_has_item_5_from_the_kernel_scripts_own_table():
    """Item 5 (MSC solve() against the one-pass baseline, <= 1.3x) from the table the bench
    runs: the default law's time over the baseline's, the worst lattice measured, the range
    and every lattice in the detail."""
    from craniosim.bench.user import kernel_ratios
    from craniosim.msc import DEFAULT_LAW

    assert DEFAULT_LAW == "consistent"
    text = _script_table({"moon": (0.200, 0.380, 0.240, 0.300), "face": (0.400, 0.560, 0.500, 0.900),
                          "moon10": (0.250, 0.500, 0.300, 0.400)})
    r = kernel_ratios(text)
    assert set(r) == {"moon", "face", "moon10"}
    assert abs(r["moon"] - 1.2) < 1e-12 and abs(r["face"] - 1.25) < 1e-12 and abs(r["moon10"] - 1.2) < 1e-12
    assert abs(kernel_ratios(text, "paper")["face"] - 1.4) < 1e-12
    rows = [x for x in issue_targets(None, text, None) if x["what"] == TARGETS["kernel"][0]]
    assert len(rows) == 1
    k = rows[0]
    assert abs(k["measured"] - 1.25) < 1e-12 and k["target"] == 1.3 and k["met"] and k["unit"] == "x"
    assert "worst face" in k["detail"] and "range 1.20-1.25x over 3 lattices" in k["detail"]
    assert "moon 1.20x" in k["detail"] and "'consistent'" in k["detail"]
    slow = _script_table({"moon": (0.183, 0.369, 0.408, 0.509), "face": (0.357, 0.561, 0.610, 0.914)})
    k = next(x for x in issue_targets(None, slow, None) if x["what"] == TARGETS["kernel"][0])
    assert abs(k["measured"] - 0.408 / 0.183) < 1e-12 and not k["met"]
    assert "NOT met" in format_targets([k])
    assert kernel_ratios("(bench_kernel.py failed: boom)") == {} and not issue_targets(None, "(bench_kernel.py failed)", None)


def test_build_stages_come_from_the_run_with_the_median_wall_time(monkeypatch, tmp_path):
    """The build row's wall time is the median of the timed runs and its stages are that
    run's (not the last run's), so the remainder row is one run's start-up and writing; the
    untimed first run (the CT file and the libraries read into the page cache) counts for
    nothing."""
    import json
    from pathlib import Path

    from craniosim.bench import user

    # the untimed warm-up build (slow: a cold page cache), then the three timed builds: the
    # median is the first of them, the last is the fastest
    walls = iter([9.0, 5.9, 6.4, 5.2])

    def fake(argv, env=None, cwd=None):
        wall = 1.0
        if "--out" in argv and "build" in argv and "no_such_input" not in " ".join(argv):
            out = Path(argv[argv.index("--out") + 1])
            out.mkdir(parents=True, exist_ok=True)
            if "--overwrite" in argv and out.name == "model":
                wall = next(walls)
            st = {"load": 0.1 * wall, "segment": 0.3 * wall, "surfaces": 0.3 * wall, "cephalometry": 0.2 * wall,
                  "tissue": 0.05 * wall}
            (out / "summary.json").write_text(json.dumps({"timing_s": st, "segmentation": {"timing_s": {"head": wall}}}))
        elif "--out" in argv and "simulate" in argv:
            out = Path(argv[argv.index("--out") + 1])
            out.mkdir(parents=True, exist_ok=True)
            (out / "summary.json").write_text(json.dumps({"timing_s": {"write_outputs": 0.1}}))
        return {"wall_s": wall, "cpu_s": wall, "rc": 0, "err": ""}

    monkeypatch.setattr(user, "time_command", fake)
    monkeypatch.setattr(user.subprocess, "run", lambda *a, **k: None)  # no compileall
    b = user.user_benchmark("phantom", repeats=3, workdir=tmp_path)["build"]
    assert b["wall_s"] == 5.9 and b["n"] == 3
    assert abs(b["stages_s"]["load"] - 0.59) < 1e-12 and b["segment_s"]["head"] == 5.9  # the 5.9 s run's
    assert abs(user.build_remainder_s(b) - 0.05 * 5.9) < 1e-9


def test_issue_table_gives_the_laws_own_one_pass_beside_item_5():
    """With ``--floor`` (as the bench runs the script) item 5's ratio is the same and its
    detail adds the consistent law's one pass alone over the baseline, per lattice."""
    from craniosim.bench.user import kernel_floor, kernel_ratios

    rows = {"moon": (0.200, 0.380, 0.300, 0.500), "face": (0.400, 0.560, 0.560, 0.900)}
    text = _script_table(rows, floor={"moon": 0.250, "face": 0.480})
    assert kernel_ratios(text) == kernel_ratios(_script_table(rows))
    assert abs(kernel_ratios(text)["face"] - 1.4) < 1e-12
    f = kernel_floor(text)
    assert abs(f["moon"] - 1.25) < 1e-12 and abs(f["face"] - 1.2) < 1e-12
    assert kernel_floor(_script_table(rows)) == {}
    k = next(x for x in issue_targets(None, text, None) if x["what"] == TARGETS["kernel"][0])
    assert abs(k["measured"] - 1.5) < 1e-12 and "one pass alone" in k["detail"] and "moon 1.25x, face 1.20x" in k["detail"]


def test_kernel_baselines_compute_what_the_kernel_does_without_checks(bench_kernel, kernel_examples):
    """``benchmarks/bench_kernel.py``'s one-pass baseline (the paper's proposals) and its
    ``--floor`` (the consistent law's) give the kernel's positions bit for bit when the
    kernel checks no limit and runs no sweep: the ratios then price only the checks,
    the corrections and the bookkeeping (and, for ``floor/base``, the law)."""
    import numpy as np

    from craniosim import msc

    bk = bench_kernel
    for name, lat, d, t, c in kernel_examples:
        n = lat.n_nodes
        ws = (np.empty(n, dtype=np.int32), np.empty((n, 3)), np.empty(n, dtype=lat.nbr.dtype))
        hold, info = msc._hold_for(lat, d, c, None)
        rig = msc._rigidity(lat, hold)  # what solve passes the one-body consistent kernel
        lev, queue, corr, chk, moved, stamp, clock, _hop = msc._workspace(lat)
        for code, anchor in ((0, False), (1, True)):
            pos = np.empty((n, 3))
            msc._KERNELS[code](lat._pos, lat.indptr, lat.nbr, lat._hrest, lat._hmat, lat._mtab,
                               np.full(n, np.inf), lat._node_rank, lat.positions, d, t, c, 0, anchor,
                               lev, np.empty((n, 3)), queue, corr, chk, moved, stamp, clock,
                               msc._visits(lat, hold, d, c) if code else hold, info, pos,
                               np.empty(n, dtype=np.int32))
            out = np.empty((n, 3))
            if code == 0:
                bk.one_pass(lat._pos, lat.indptr, lat.nbr, lat._hrest, lat._hmat, lat._mtab,
                            lat._node_rank, lat.positions, d, t, c, *ws, out)
            else:
                bk.one_pass_consistent(lat._pos, lat.indptr, lat.nbr, lat._hrest, lat._hmat, lat._mtab,
                                       lat._node_rank, lat.positions, d, t, c, *ws, out, rig)
            assert np.array_equal(out, pos), (name, msc.LAWS[code])
            assert np.abs(pos - lat.positions).max() > 0.5  # the drivers moved the lattice


def _then_and_now():
    from scripts import load_script

    return load_script("then_and_now")


def test_then_and_now_states_the_issues_targets_as_ratios_in_one_run():
    """``benchmarks/then_and_now.py``: a target in seconds on the issue's figure becomes a
    ratio now / then; a case whose target is a ratio of its own, or another tree of then,
    gets none."""
    tn = _then_and_now()
    assert tn.ISSUE_FIGURES["build"] == (8.55, 5.0) and tn.ISSUE_FIGURES["demo"] == (10.3, 5.0)
    build = tn.compare_row("build", {"wall_s": 9.8, "cpu_s": 11.0}, {"wall_s": 5.5, "cpu_s": 9.35})
    assert round(build["ratio"], 4) == round(5.5 / 9.8, 4) and build["cpu_ratio"] == 0.85
    assert build["target_ratio"] == 5.0 / 8.55 and build["met"] is True
    demo = tn.compare_row("demo", {"wall_s": 10.0, "cpu_s": 9.0}, {"wall_s": 5.0, "cpu_s": 6.0})
    assert demo["target_ratio"] == 5.0 / 10.3 and demo["met"] is False  # 0.5 > 0.485
    assert "target_ratio" not in tn.compare_row("help", {"wall_s": 1, "cpu_s": 1}, {"wall_s": 0.1, "cpu_s": 0.1})
    other = tn.compare_row("build", {"wall_s": 9.8, "cpu_s": 11.0}, {"wall_s": 5.5, "cpu_s": 9.35}, issue=False)
    assert other["issue_s"] is None and "met" not in other
    # the issue built and simulated vhf_head_ct.nrrd: its figures do not judge another CT's build
    assert tn.same_input("build", "/x/vhf_head_ct.nrrd") and not tn.same_input("build", "phantom")
    assert not tn.same_input("simulate", "/x/other.nrrd") and tn.same_input("demo", "/x/other.nrrd")


def test_then_and_now_runs_both_trees_alternately_and_leaves_nothing(tmp_path):
    """The tree of then comes from git history into the scratch folder; both run the case;
    a scratch folder that holds files of someone else is refused."""
    import pytest

    tn = _then_and_now()
    if not (tn.REPO / ".git").exists():
        pytest.skip("not a git checkout: no history to export")
    res = tn.then_and_now("HEAD", ct="phantom", repeats=2, workdir=tmp_path / "scratch", cases=("help",))
    row = res["rows"]["help"]
    assert res["issue"] is False and row["then_s"] > 0 and row["now_s"] > 0 and row["issue_s"] is None
    assert (tmp_path / "scratch" / "then_tree" / "src" / "craniosim" / "__init__.py").exists()
    table = tn.format_table(res)
    assert "| `craniosim --help` |" in table and "logical cores" in table
    keep = tmp_path / "theirs"
    keep.mkdir()
    (keep / "notes.txt").write_text("mine")
    with pytest.raises(SystemExit, match="not empty"):
        tn.then_and_now("HEAD", workdir=keep, cases=("help",))
    assert (keep / "notes.txt").read_text() == "mine"
    with pytest.raises(SystemExit, match="is not a commit"):
        tn.then_and_now("no-such-commit-x", workdir=tmp_path / "s2", cases=("help",))
    assert not (tmp_path / "s2").exists()


def test_bench_runs_the_then_and_now_script_of_the_checkout():
    """``craniosim bench``'s then-and-now rows come from the checkout's script, run with the
    issue's commit from the git history (here only ``--help``, once per tree)."""
    import pytest

    from craniosim.bench.user import ISSUE_FILED, then_and_now

    import subprocess

    tn = _then_and_now()
    if not (tn.REPO / ".git").exists():
        pytest.skip("not a git checkout: no history to export")
    res = then_and_now(repeats=1, cases=("help",))
    known = subprocess.run(["git", "-C", str(tn.REPO), "cat-file", "-e", f"{ISSUE_FILED}^{{commit}}"],
                           capture_output=True).returncode == 0
    if not known:  # a shallow clone: the one-line reason, no table
        assert set(res) == {"error"} and f"{ISSUE_FILED} is not a commit" in res["error"]
        return
    assert "error" not in res, res.get("error")
    assert res["issue"] is True and res["then"] == ISSUE_FILED
    row = res["rows"]["help"]
    assert row["issue_s"] == 0.86 and row["then_s"] > row["now_s"] > 0  # the old package imported numba and scipy
    assert "| `craniosim --help` |" in res["table"]


def test_a_source_tree_that_does_not_hold_the_package_is_refused(tmp_path):
    """``bench.user.prepare_tree``: a ``src`` folder without craniosim is named, not timed."""
    import pytest

    from craniosim.bench.user import prepare_tree, tree_env
    from craniosim.errors import CraniosimError

    assert tree_env(tmp_path)["PYTHONPATH"] == str(tmp_path) and "NUMBA_CACHE_DIR" not in tree_env(tmp_path)
    with pytest.raises(CraniosimError, match=f"PYTHONPATH={tmp_path} imports craniosim from"):
        prepare_tree(tmp_path)
