"""Then and now: issue 15's commands, run by the code the issue measured and by this tree, in one run.

Usage::

    python benchmarks/then_and_now.py [--then COMMIT] [--ct CT] [--repeats N] [--case NAME ...]
                                      [--out DIR] [--json FILE]

Issue 15 measured what a user waits for on the code of commit ``0fb1573`` (``build vhf``
8.55 s, ``demo`` 10.3 s, ...) and set targets in seconds (``build vhf`` and ``demo`` 5 s
each) on "this kind of machine". The machines of this kind change speed from hour to hour
(the same build takes 1.75x the CPU time at a slow hour as at a fast one), so a time in
seconds says as much about the hour as about the code. This script asks the question in
one run instead: it exports ``--then`` from this checkout's git history into a temporary
folder (``git archive``; the checkout itself is not touched) and times the issue's
commands with both trees, alternately (then, now, then, now, ...), so that both see the
same machine:

* ``craniosim --help``;
* ``craniosim build CT --out DIR``;
* ``craniosim simulate MODEL --preset setback --out DIR`` with and without
  ``--no-pictures`` (each tree's own model, built by it);
* ``craniosim demo --out DIR``.

Each command runs in a fresh process of this Python (``python -m craniosim``, with
``PYTHONPATH`` choosing the tree), with the BLAS / OpenMP threads pinned to one and
bytecode caches on (:func:`craniosim.bench.user.tree_env`), into a new output folder,
after one untimed run per command and tree (the CT in the page cache, each tree's numba
kernels compiled into its own cache). The table gives the medians of the wall and CPU
(user + system) seconds, the ratio now / then, the issue's own figure for the code of
then (for ``build`` and ``simulate`` only when the CT is ``vhf_head_ct.nrrd``, as the
issue's was), and where the issue set a target in seconds, the target as a ratio
(target / issue's figure): on a machine that runs both trees k times slower than the
issue's, the target in seconds becomes k times the target, which the ratio now / then
meets exactly when it is at most target / issue's figure. That assumes the hour slows
both trees alike; the column ``then / issue's figure`` shows how far the hour is from the
issue's. The CPU model and the load averages before and after are printed with the table.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import shutil
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

import numpy as np

from craniosim.bench.machine import machine
from craniosim.bench.user import ISSUE_FIGURES, ISSUE_FILED, prepare_tree, time_command, tree_env
from craniosim.errors import CraniosimError

#: the cases the issue timed on vhf_head_ct.nrrd (its figures hold for that CT only)
VHF_CASES = frozenset({"build", "simulate", "no-pictures"})

#: how the table names each case
LABELS = {"help": "craniosim --help", "build": "build CT", "simulate": "simulate --preset setback",
          "no-pictures": "simulate --preset setback --no-pictures", "demo": "demo"}

REPO = Path(__file__).resolve().parents[1]


def export_tree(commit: str, dest: Path, repo: Path = REPO) -> Path:
    """Write ``commit``'s files from ``repo``'s history into ``dest``; return its ``src`` folder."""
    out = subprocess.run(["git", "-C", str(repo), "archive", "--format=tar", commit], capture_output=True)
    if out.returncode:
        raise SystemExit(f"then_and_now: git archive {commit} in {repo}: {out.stderr.decode().strip()}")
    dest.mkdir(parents=True, exist_ok=True)
    with tarfile.open(fileobj=io.BytesIO(out.stdout)) as tar:
        if hasattr(tarfile, "data_filter"):  # Python 3.11.4+
            tar.extractall(dest, filter="data")
        else:
            tar.extractall(dest)
    src = dest / "src"
    if not (src / "craniosim" / "__init__.py").exists():
        raise SystemExit(f"then_and_now: {commit} has no src/craniosim package")
    return src


def resolve(commit: str, repo: Path = REPO) -> str:
    """``commit``'s full hash in ``repo`` (a one-line error where it names none)."""
    out = subprocess.run(["git", "-C", str(repo), "rev-parse", "--verify", "--quiet", f"{commit}^{{commit}}"],
                         capture_output=True, text=True)
    if out.returncode:
        raise SystemExit(f"then_and_now: {commit} is not a commit of {repo}")
    return out.stdout.strip()


def commands(ct: str, model: Path, out: Path) -> dict[str, tuple[list[str], Path | None]]:
    """The timed cases: command line (after ``python -m craniosim``) and output folder (under ``out``)."""
    sim = ["simulate", str(model), "--preset", "setback"]
    cases: dict[str, tuple[list[str], Path | None]] = {"help": (["--help"], None)}
    for name, argv, folder in (("build", ["build", ct], "build"), ("simulate", sim, "simulate"),
                               ("no-pictures", [*sim, "--no-pictures"], "simulate_np"),
                               ("demo", ["demo"], "demo")):
        cases[name] = ([*argv, "--out", str(out / folder)], out / folder)
    return cases


def _run(name: str, tree: str, case: tuple[list[str], Path | None], env: dict[str, str]) -> dict:
    argv, out = case
    if out is not None:  # the case's own output folder, written by its previous run: a fresh one each time
        shutil.rmtree(out, ignore_errors=True)
    r = time_command([sys.executable, "-m", "craniosim", *argv], env)
    if r["rc"]:
        raise SystemExit(f"then_and_now: {tree} {name} failed (exit {r['rc']}): {r['err']}")
    return r


def same_input(name: str, ct: str) -> bool:
    """Whether the case ``name`` run on ``ct`` is what the issue timed (build and simulate
    on vhf_head_ct.nrrd; ``--help`` and the demo need no CT).

    >>> same_input("build", "/data/vhf_head_ct.nrrd"), same_input("build", "phantom"), same_input("demo", "phantom")
    (True, False, True)
    """
    return name not in VHF_CASES or Path(ct).name == "vhf_head_ct.nrrd"


def compare_row(name: str, then_med: dict, now_med: dict, issue: bool = True) -> dict:
    """One case's row: the two trees' median ``wall_s`` / ``cpu_s``, the ratios, and (with
    ``issue``: the tree of then is the issue's) the issue's figure and target (module notes).

    >>> r = compare_row("build", {"wall_s": 9.8, "cpu_s": 11.0}, {"wall_s": 5.5, "cpu_s": 9.4})
    >>> round(r["ratio"], 3), round(r["target_ratio"], 3), r["met"]
    (0.561, 0.585, True)
    """
    issue_s, target_s = ISSUE_FIGURES.get(name, (None, None)) if issue else (None, None)
    row = {"then_s": then_med["wall_s"], "now_s": now_med["wall_s"], "then_cpu_s": then_med["cpu_s"],
           "now_cpu_s": now_med["cpu_s"], "ratio": now_med["wall_s"] / then_med["wall_s"],
           "cpu_ratio": now_med["cpu_s"] / then_med["cpu_s"], "issue_s": issue_s, "target_s": target_s}
    if issue_s and target_s:
        row["target_ratio"] = target_s / issue_s
        row["met"] = row["ratio"] <= row["target_ratio"]
    return row


def then_and_now(then: str = ISSUE_FILED, ct: str | None = None, repeats: int = 3, workdir: Path | None = None,
                 cases: tuple[str, ...] = tuple(ISSUE_FIGURES)) -> dict:
    """Time ``cases`` with the tree of ``then`` and this one, alternately; medians and ratios (module notes).

    Returns a dict with ``machine``, ``then``, ``ct``, ``repeats``, ``load_before`` /
    ``load_after`` and ``rows``: case -> ``then_s, now_s, then_cpu_s, now_cpu_s,
    ratio, cpu_ratio, issue_s, target_s`` and, where the issue has a target in seconds,
    ``target_ratio`` and ``met``.
    """
    if ct is None:
        from craniosim.bench.suite import vhf_path

        ct = str(vhf_path() or "phantom")
    full = resolve(then)
    try:
        issue = full == resolve(ISSUE_FILED)
    except SystemExit:  # a history without the issue's commit (a shallow clone)
        issue = False
    if workdir and Path(workdir).exists() and any(Path(workdir).iterdir()):
        raise SystemExit(f"then_and_now: {workdir} is not empty (the scratch folder must be new or empty)")
    tmp = Path(workdir) if workdir else Path(tempfile.mkdtemp(prefix="then-and-now-"))
    tmp.mkdir(parents=True, exist_ok=True)
    res: dict = {"machine": machine(), "then": then, "ct": ct, "repeats": repeats, "issue": issue,
                 "load_before": os.getloadavg()}
    try:
        trees = {"then": export_tree(then, tmp / "then_tree"), "now": REPO / "src"}
        envs = {t: tree_env(src) for t, src in trees.items()}
        for t, src in trees.items():
            try:
                prepare_tree(src)
            except CraniosimError as exc:
                raise SystemExit(f"then_and_now: {t}: {exc}") from None
        # each tree's model (for simulate), built by it, then one untimed run of every case
        argv = {t: commands(ct, tmp / f"{t}_model", tmp / f"{t}_out") for t in trees}
        for t in trees:
            if {"simulate", "no-pictures"} & set(cases):
                _run("build", t, (["build", ct, "--out", str(tmp / f"{t}_model")], None), envs[t])
            for name in cases:
                _run(name, t, argv[t][name], envs[t])
        runs: dict[str, dict[str, list[dict]]] = {name: {t: [] for t in trees} for name in cases}
        for _ in range(max(1, repeats)):
            for name in cases:
                for t in trees:
                    runs[name][t].append(_run(name, t, argv[t][name], envs[t]))
        rows = {}
        for name in cases:
            med = {t: {k: float(np.median([r[k] for r in runs[name][t]])) for k in ("wall_s", "cpu_s")} for t in trees}
            rows[name] = compare_row(name, med["then"], med["now"], res["issue"] and same_input(name, ct))
        res["rows"] = rows
    finally:
        res["load_after"] = os.getloadavg()
        if not workdir:
            shutil.rmtree(tmp, ignore_errors=True)
    return res


def format_table(res: dict) -> str:
    """The result of :func:`then_and_now` as a Markdown table with its machine line."""
    then = res["then"]
    lines = [f"machine: {res['machine']}; load average before {res['load_before'][0]:.2f}, "
             f"after {res['load_after'][0]:.2f}; CT {Path(res['ct']).name}; medians of {res['repeats']} runs each, "
             f"then ({then}) and now alternating",
             "",
             f"| command | then ({then}) s | now s | now / then | CPU then / now s | CPU now / then "
             "| issue's figure s | then / issue's figure | target s | target / issue's figure | met |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in res["rows"].items():
        issue = f"{r['issue_s']:.2f}" if r["issue_s"] else ""
        hour = f"{r['then_s'] / r['issue_s']:.2f}" if issue else ""
        target = f"{r['target_s']:.1f}" if r["target_s"] and issue else ""
        tr = f"{r['target_ratio']:.3f}" if "target_ratio" in r else ""
        met = ("yes" if r["met"] else "NO") if "met" in r else ""
        lines.append(f"| `{LABELS.get(name, name)}` | {r['then_s']:.2f} | {r['now_s']:.2f} | {r['ratio']:.3f} | "
                     f"{r['then_cpu_s']:.2f} / {r['now_cpu_s']:.2f} | {r['cpu_ratio']:.3f} | {issue} | {hour} | {target} | "
                     f"{tr} | {met} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--then", default=ISSUE_FILED, help=f"the commit to compare with (default {ISSUE_FILED}, the issue's)")
    ap.add_argument("--ct", help="the CT to build and simulate (default vhf_head_ct.nrrd beside the checkout)")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs per command and tree (default 3)")
    ap.add_argument("--case", action="append", choices=list(ISSUE_FIGURES), help="only these commands (repeatable)")
    ap.add_argument("--out", type=Path, help="scratch folder, kept (default a temporary one, removed)")
    ap.add_argument("--json", type=Path, help="also write the result as JSON (a new file)")
    args = ap.parse_args(argv)
    if args.repeats < 1:
        ap.error("--repeats must be at least 1")
    if args.json is not None and args.json.exists():
        ap.error(f"--json {args.json} exists (this script writes only new files)")
    res = then_and_now(args.then, args.ct, args.repeats, args.out, tuple(args.case or ISSUE_FIGURES))
    print(format_table(res))
    if args.json is not None:
        args.json.write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
