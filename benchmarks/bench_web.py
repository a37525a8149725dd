"""Browser planner latency: slider change -> updated face drawn, measured in Chromium.

Usage: python benchmarks/bench_web.py MODEL_DIR [--changes N] [--engines msc,elastic] [--json PATH]
       [--screenshot PNG] [--segment NAME] [--gl-compositing] [--python EXE]

Starts ``craniosim serve MODEL_DIR --preset setback --amount 6`` and Chromium (Debian's
package, driven by Playwright, WebGL in software on SwiftShader, window 1366 x 768),
selects the segment the plan moves (the BSSO distal segment), focuses its ``anterior``
slider and presses the arrow keys N times per engine (N/2 right, N/2 left; each press a
0.1 mm change of the move, so every change moves the face), waiting after each press
until the page has drawn the new face. Per change, from the page's clock:

* ``latency``: key press -> the first animation frame after the new face was drawn in the
  page (vtk.js has rendered it; the picture goes to the screen with this frame);
* ``frame``: key press -> the animation frame after that one;

and its split: ``solve`` (boundary conditions + MSC or elastic solve, on the server),
``blend`` (the skin outside the modelled region), ``server other`` (the rest of the
server's work before the face is sent: the face's arrays and publishing them),
``transfer`` (the rest up to the face's arrival in the page: the key's state change to
the server, the face's message back, queueing in the browser), ``draw`` (arrival -> that
animation frame: the arrays into vtk.js, its render, the wait for the frame), and ``draw``
split again where the page records its steps (this version's ``data/web/planner.js``):
``js`` (arrival -> vtk.js has rendered: the arrays into vtk.js, vtk.js's buffers and draw
calls) and ``gl`` (-> WebGL has finished drawing: the page reads one pixel back); the rest
of ``draw`` is the wait for the animation frame.

Half-way (after N/2 changes) the face the page draws (vtk.js's points) is compared with
what ``craniosim simulate`` predicts for the same plan; the run fails if they differ by
more than float32 rounding. Prints p50 and p95 per engine with the CPU model and load
average, the bytes the server sent per change and the CPU time the server and Chromium
used per change (less sensitive to other jobs on the machine than the latencies).

``--gl-compositing`` runs Chromium with the switches used before 2026-12-16 (the page
composited by SwiftShader, not in software); ``--python`` runs the server with another
interpreter (another checkout's, to compare the two in one session).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

#: The page's vtk.js points of the polydata with ``n`` points (any version of the page).
DRAWN_POINTS_JS = """(n) => { const v = trame.refs.view.$.provides.view;
  for (const a of v.renderer.getActors()) { const d = a.getMapper() && a.getMapper().getInputData();
    if (d && d.getPoints() && d.getPoints().getNumberOfPoints() === n) return Array.from(d.getPoints().getData()); }
  return null; }"""


def percentile(x: list[float], q: float) -> float:
    import numpy as np

    a = np.asarray(x, dtype=float)
    return float(np.percentile(a, q)) if a.size and not np.isnan(a).all() else float("nan")


def check_face(model, page_points, anterior_mm: float, engine: str) -> float:
    """Largest distance (mm) between the page's moving skin and simulate's for distal anterior = x."""
    import dataclasses

    import numpy as np

    from craniosim.plan import DIRECTIONS, preset
    from craniosim.simulate import simulate
    from craniosim.webplanner import moving_part

    plan = preset("setback", 6)
    move = dataclasses.replace(plan.moves[0], translation=anterior_mm * DIRECTIONS["anterior"])
    expected = simulate(model, dataclasses.replace(plan, moves=(move,)), engine=engine).skin_post.vertices
    _, used = moving_part(model)
    page = np.asarray(page_points, dtype=np.float64).reshape(-1, 3)
    return float(np.abs(page - expected[used]).max())


def cpu_seconds(root: int) -> dict[str, float]:
    """CPU seconds (user + system) used so far by a process's descendants, by kind (Linux ``/proc``).

    ``server``: the ``craniosim serve`` process; ``browser``: Chromium's processes (all of
    them), of which ``gpu`` (its GPU process: WebGL on SwiftShader, the page's compositing)
    and ``renderer`` (the page: JavaScript, vtk.js, layout). Zeros where there is no ``/proc``.
    """
    tick = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    procs = {}
    for d in os.listdir("/proc") if os.path.isdir("/proc") else ():
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as fh:
                st = fh.read()
            with open(f"/proc/{d}/cmdline", "rb") as fh:
                cmd = fh.read().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        f = st[st.rindex(")") + 2:].split()
        procs[int(d)] = (int(f[1]), (int(f[11]) + int(f[12])) / tick, cmd)
    out = {"server": 0.0, "browser": 0.0, "gpu": 0.0, "renderer": 0.0}
    for pid, (ppid, cpu, cmd) in procs.items():
        p = ppid
        while p and p != root and p in procs:
            p = procs[p][0]
        if p != root:
            continue
        if "craniosim" in cmd and " serve " in cmd:
            out["server"] += cpu
        elif "chrom" in cmd:
            out["browser"] += cpu
            for kind, switch in (("gpu", "--type=gpu-process"), ("renderer", "--type=renderer")):
                if switch in cmd:
                    out[kind] += cpu
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("model", help="model folder (craniosim build ... --out MODEL_DIR)")
    ap.add_argument("--changes", type=int, default=100)
    ap.add_argument("--engines", default="msc,elastic")
    ap.add_argument("--segment", default="distal", help="the segment whose slider is moved (default: distal)")
    ap.add_argument("--json", default=None, help="also write the per-change numbers here")
    ap.add_argument("--screenshot", default=None, help="a picture of the page after the run")
    ap.add_argument("--gl-compositing", action="store_true",
                    help="Chromium's switches before 2026-12-16 (page composited by SwiftShader)")
    ap.add_argument("--python", default=None, help="interpreter that runs the server (default: this one)")
    args = ap.parse_args(argv)

    import numpy as np
    from playwright.sync_api import sync_playwright

    from craniosim.bench.browser import (CHROMIUM_ARGS, CHROMIUM_ARGS_GL_COMPOSITING, PAGE_HOOKS, chromium_path,
                                         start_server, stop_server)
    from craniosim.bench.machine import machine
    from craniosim.tissue import load_model
    from craniosim.webplanner import moving_part

    exe = chromium_path()
    if exe is None:
        print("no Chromium found (apt-get install chromium, or set CRANIOSIM_CHROMIUM)", file=sys.stderr)
        return 2
    model = load_model(args.model)
    n_moving = int(moving_part(model)[1].size)
    chromium_args = CHROMIUM_ARGS_GL_COMPOSITING if args.gl_compositing else CHROMIUM_ARGS
    proc, url = start_server(args.model, "--preset", "setback", "--amount", "6", "-q", python=args.python)
    out: dict = {"machine": machine(), "load_before": os.getloadavg(), "url": url, "chromium_args": list(chromium_args),
                 "server_python": args.python or sys.executable, "engines": {}, "face_check_mm": {}}
    failed = []
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=exe, args=list(chromium_args))
            page = browser.new_page(viewport={"width": 1366, "height": 768})
            page.add_init_script(PAGE_HOOKS)
            received: list[int] = []

            def on_ws(ws) -> None:
                ws.on("framereceived", lambda payload: received.append(len(payload)))

            page.on("websocket", on_ws)
            page.goto(url)
            page.wait_for_function("window.__csFrames.length > 0 && window.__csFrames[0].raf2", timeout=60000)

            def settle(n: int) -> None:  # a scene update after the n-th frame has been drawn
                page.wait_for_function(f"window.__csFrames.length > {n} && window.__csFrames[{n}].raf2", timeout=60000)

            if page.evaluate("trame.state.get('segment')") != args.segment:
                n = page.evaluate("window.__csFrames.length")
                page.evaluate(f"trame.state.set('segment', {args.segment!r})")
                settle(n)
            thumb = page.locator("#slider-anterior ~ .v-slider-thumb")
            for engine in args.engines.split(","):
                if page.evaluate("trame.state.get('engine')") != engine:
                    n = page.evaluate("window.__csFrames.length")
                    page.click(f"#engine-{engine}")
                    settle(n)
                thumb.focus()
                rows = []
                cpu0 = cpu_seconds(os.getpid())
                keys = ["ArrowRight"] * (args.changes // 2) + ["ArrowLeft"] * (args.changes - args.changes // 2)
                for i, key in enumerate(["ArrowRight", "ArrowLeft"] * 3 + keys):  # 6 warm-up changes
                    n, f0 = page.evaluate("[window.__csFrames.length, trame.state.get('frame')]")
                    b0 = sum(received)
                    page.keyboard.press(key)
                    page.wait_for_function(f"window.__csFrames.length > {n} && window.__csFrames[{n}].raf2",
                                           timeout=30000, polling="raf")
                    frame, t_key = page.evaluate(f"[window.__csFrames[{n}], window.__csKeys[window.__csKeys.length - 1]]")
                    timing = frame.get("timing")
                    if timing is None:  # a page without the face's messages: the timing comes with the state
                        page.wait_for_function(f"trame.state.get('frame') > {f0}")
                        timing = page.evaluate("trame.state.get('timing')")
                    if i == 6 + args.changes // 2 - 1:  # half-way: is the face drawn the one simulate predicts?
                        anterior = float(page.evaluate("trame.state.get('dof_anterior')"))
                        points = page.evaluate(DRAWN_POINTS_JS, n_moving)
                        err = float("inf") if points is None else check_face(model, points, anterior, engine)
                        out["face_check_mm"][engine] = {"anterior_mm": anterior, "max_abs_mm": err}
                        if not err <= 1e-3:
                            failed.append(f"{engine}: the page's face differs from simulate's by {err:.3g} mm "
                                          f"(distal anterior {anterior:+.1f} mm)")
                    if i < 6:
                        continue
                    server = float(timing["total"])
                    steps = frame.get("steps") or {}
                    rows.append({
                        "js": steps["rendered"] - frame["loaded"] if steps else float("nan"),
                        "gl": frame["rendered"] - steps["rendered"] if steps else float("nan"),
                        "latency": frame["raf1"] - t_key, "frame": frame["raf2"] - t_key, "timing": timing,
                        "solve": timing["solve"], "blend": timing["blend"],
                        "server_other": server - timing["solve"] - timing["blend"],
                        "transfer": frame["loaded"] - t_key - server, "draw": frame["raf1"] - frame["loaded"],
                        "bytes": sum(received) - b0,
                    })
                out["engines"][engine] = rows
                cpu1 = cpu_seconds(os.getpid())
                out.setdefault("cpu_ms_per_change", {})[engine] = {
                    k: 1000 * (cpu1[k] - cpu0[k]) / max(len(rows) + 6, 1) for k in cpu0}
            if args.screenshot:
                page.screenshot(path=args.screenshot)
            browser.close()
    finally:
        stop_server(proc)
    out["load_after"] = os.getloadavg()
    print(f"craniosim browser planner latency  {out['machine']}")
    print(f"Chromium {exe} ({' '.join(chromium_args)}), 1366x768; server {out['server_python']}; load average "
          f"before {out['load_before'][0]:.2f}, after {out['load_after'][0]:.2f}; model {args.model}; "
          f"{args.changes} changes per engine of the {args.segment} segment")
    cols = ("latency", "frame", "solve", "blend", "server_other", "transfer", "draw", "js", "gl")
    print(f"{'engine':8s} {'':4s} " + " ".join(f"{c:>12s}" for c in cols) + f" {'kB/change':>10s}")
    for engine, rows in out["engines"].items():
        for q in (50, 95):
            vals = [percentile([r[c] for r in rows], q) for c in cols]
            kb = percentile([r["bytes"] for r in rows], q) / 1024
            print(f"{engine:8s} p{q:<3d} " + " ".join(f"{v:10.1f}ms" for v in vals) + f" {kb:10.1f}")
    for engine, c in out.get("cpu_ms_per_change", {}).items():
        print(f"{engine}: CPU per change (warm-up included) server {c['server']:.1f} ms, Chromium {c['browser']:.1f} ms "
              f"(GPU process {c['gpu']:.1f}, page {c['renderer']:.1f}; the machine's other jobs not counted)")
    for engine, c in out["face_check_mm"].items():
        print(f"{engine}: face drawn at distal anterior {c['anterior_mm']:+.1f} mm vs simulate: "
              f"max |difference| {c['max_abs_mm']:.2g} mm")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=2)
    for f in failed:
        print(f"FAILED: {f}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    t0 = time.perf_counter()
    rc = main()
    print(f"({time.perf_counter() - t0:.0f} s)")
    sys.exit(rc)
