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
                                    segment_s={"head": 1.0, "bone": 0.3, "mandible": 0.7})}
    return res


def test_table_names_machine_load_and_every_ratio():
    res = _user_results()
    text = format_user(res)
    assert "Some CPU" in text and "before: 1.00 2.00 3.00" in text
    for fragment in ("1.50x / 1.20x", "1.03x / 1.01x", "1.40x / 1.30x", "numpy import", "--no-pictures",
                     "build vhf_head_ct.nrrd", "mandible", "of which pictures"):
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
    rows = issue_targets(_user_results(), kernel, suite)
    by = {r["what"]: r for r in rows}
    assert {r["target"] for r in rows} == {v[1] for v in TARGETS.values()}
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


def test_first_run_is_measured_in_fresh_cache_cycles_into_new_folders(monkeypatch, tmp_path):
    """Each cycle: a new numba cache folder, ``craniosim warmup`` into it, then the first and
    the warm simulations, every one into a folder of its own (none with --overwrite); the
    ratio is of the medians over the cycles."""
    import json
    from pathlib import Path

    from craniosim.bench import user

    calls = []
    walls = iter([1.3, 1.0, 1.5, 1.1, 0.9, 1.4, 1.2, 1.0, 1.6])  # first, warm, pictures per cycle

    def fake(argv, env=None, cwd=None):
        calls.append((list(argv), (env or {}).get("NUMBA_CACHE_DIR")))
        wall = 1.0
        if "--out" in argv and ("build" in argv or "simulate" in argv) and "no_such_input" not in " ".join(argv):
            out = Path(argv[argv.index("--out") + 1])
            out.mkdir(parents=True, exist_ok=True)
            (out / "summary.json").write_text(json.dumps({"timing_s": {"write_outputs": 0.1}}))
            if "--preset" in argv and "--amount" not in argv and "s_cold" not in str(out):
                wall = next(walls)
        return {"wall_s": wall, "cpu_s": wall, "rc": 0, "err": ""}

    monkeypatch.setattr(user, "time_command", fake)
    monkeypatch.setattr(user.subprocess, "run", lambda *a, **k: None)  # no compileall
    res = user.user_benchmark("phantom", repeats=3, workdir=tmp_path)
    sims = [(a, c) for a, c in calls if "simulate" in a and "--preset" in a and "--amount" not in a
            and "no_such_input" not in " ".join(a)]
    warmups = [c for a, c in calls if a[-1] == "warmup"]
    assert len(warmups) == 3 and len(set(warmups)) == 3 and all(warmups)
    timed = [(a, c) for a, c in sims if "s_cold" not in a[a.index("--out") + 1]]
    assert len(timed) == 9 and all("--overwrite" not in a for a, _ in timed)
    assert len({a[a.index("--out") + 1] for a, _ in timed}) == 9  # a new folder each
    for i, cache in enumerate(warmups):  # each cycle's three runs use its fresh cache, after its warm-up
        cyc = timed[3 * i: 3 * i + 3]
        assert all(c == cache for _, c in cyc)
        assert calls.index((cyc[0][0], cache)) > calls.index(([*user._craniosim(), "-q", "warmup"], cache))
        assert ["--no-pictures" in a for a, _ in cyc] == [True, True, False]
    s = res["simulate"]
    assert s["first_after_warmup"]["wall_s"] == 1.2 and s["warm"]["wall_s"] == 1.0 and s["pictures"]["wall_s"] == 1.5
    assert abs(s["first_over_warm"] - 1.2) < 1e-12 and s["first_after_warmup"]["n"] == 3
