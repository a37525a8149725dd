"""Driving the browser planner from Python: the server process, the browser, the page's timing hooks.

Used by the browser tests (``tests/test_webplanner.py``) and the latency benchmark
(``benchmarks/bench_web.py``). The browser is Debian's ``chromium`` package driven by
Playwright for Python (``pip install playwright``; Playwright's own browser downloads are
not needed). WebGL runs on SwiftShader (software) where there is no GPU.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

#: Chromium's command-line switches without a GPU or a display: WebGL in software
#: (SwiftShader, through ANGLE) and the page composited in software, as Chromium itself
#: composites where it finds no usable GPU.
CHROMIUM_ARGS = ("--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist",
                 "--disable-gpu-compositing", "--disable-dev-shm-usage")
#: The switches before 2026-12-16: the page composited by SwiftShader too (GL compositing
#: forced through ``--ignore-gpu-blocklist``): each frame a full-window redraw in software,
#: and SwiftShader's worker threads busy even while the page is still.
CHROMIUM_ARGS_GL_COMPOSITING = tuple(a for a in CHROMIUM_ARGS if a != "--disable-gpu-compositing")

#: Page script (add it before the page loads): records every face or scene the page draws
#: (``window.__csFrames``) and the time of every key press (``window.__csKeys``; capture
#: phase, before the page's own handlers). A face that came as the planner's message
#: (``data/web/planner.js``) is recorded with its frame number, the server's timing, when
#: it arrived (``loaded``) and when it was drawn (``rendered``: vtk.js has rendered it and,
#: asked to by ``__csFinish``, the page has waited for WebGL to finish the drawing, by
#: reading a pixel back); a scene update (trame-vtk's synchronisation) when it was loaded
#: and, a microtask later, ``rendered`` (the render is only queued by then). Then, for
#: both, the next two animation frames (``raf1``, ``raf2``).
PAGE_HOOKS = """
window.__csFrames = [];
window.__csKeys = [];
window.__csFinish = true;
window.__csLoaded = (info) => {
  const now = performance.now();
  const face = info && info.arrived !== undefined;
  const f = face ? {loaded: info.arrived, rendered: info.applied, frame: info.frame, timing: info.timing,
                  steps: info.steps}
                 : {loaded: now};
  window.__csFrames.push(f);
  if (!face) Promise.resolve().then(() => { f.rendered = performance.now(); });
  requestAnimationFrame(() => { f.raf1 = performance.now();
    requestAnimationFrame(() => { f.raf2 = performance.now(); }); });
};
window.addEventListener('keydown', () => window.__csKeys.push(performance.now()), true);
"""


def chromium_path() -> str | None:
    """The Chromium executable: ``$CRANIOSIM_CHROMIUM``, ``/usr/bin/chromium`` or one on the PATH.

    Returns
    -------
    str or None
        None when there is none.
    """
    for cand in (os.environ.get("CRANIOSIM_CHROMIUM"), "/usr/bin/chromium", shutil.which("chromium"),
                 shutil.which("chromium-browser")):
        if cand and Path(cand).is_file() and os.access(cand, os.X_OK):
            return cand
    return None


def start_server(model_dir: str | Path, *args: str, timeout: float = 120.0, cwd: str | Path | None = None,
                 env: dict | None = None, python: str | None = None) -> tuple[subprocess.Popen, str]:
    """Start ``craniosim serve MODEL_DIR --port 0 ARGS...`` and wait for its address.

    Parameters
    ----------
    model_dir : str or Path
        The model folder.
    *args : str
        More command-line arguments.
    timeout : float
        Seconds to wait for the address line.
    cwd : str or Path, optional
        The server's working folder.
    env : dict, optional
        Its environment (default: this one's, with one BLAS thread).
    python : str, optional
        The Python interpreter that runs craniosim (default: this one; another checkout's
        to compare the two).

    Returns
    -------
    (subprocess.Popen, str)
        The process and the page's URL; ``proc.output`` collects the lines it prints.

    Raises
    ------
    RuntimeError
        When the server exits or prints no address in time (its output in the message).
    """
    e = dict(os.environ if env is None else env)
    e.setdefault("OMP_NUM_THREADS", "1")
    e.setdefault("OPENBLAS_NUM_THREADS", "1")
    cmd = [python or sys.executable, "-m", "craniosim", "serve", str(model_dir), "--port", "0", *args]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=cwd, env=e)
    lines: list[str] = []
    found = threading.Event()

    def drain() -> None:  # read the output for the server's lifetime, so its pipe never fills
        for line in proc.stdout:
            lines.append(line.rstrip("\n"))
            if "craniosim planner: http://" in line:
                found.set()

    threading.Thread(target=drain, daemon=True).start()
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end and proc.poll() is None and not found.wait(0.05):
        pass
    for line in lines:
        m = re.search(r"craniosim planner: (http://\S+)", line)
        if m:
            proc.output = lines  # type: ignore[attr-defined]
            return proc, m.group(1)
    proc.kill()
    proc.wait()
    raise RuntimeError(f"craniosim serve gave no address ({' '.join(cmd)}):\n" + "\n".join(lines))


def stop_server(proc: subprocess.Popen, timeout: float = 20.0) -> int:
    """Stop a server as Ctrl-C would (SIGINT) and return its exit status.

    Parameters
    ----------
    proc : subprocess.Popen
        A process from :func:`start_server`.
    timeout : float
        Seconds to wait before killing it.

    Returns
    -------
    int
        The exit status (-9 when it had to be killed).
    """
    import signal

    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            return -9
    return int(proc.returncode)
