"""Run one pure computation in a forked child process while the caller goes on.

The model build spends most of its time in single-threaded libraries that hold Python's
global interpreter lock (fast-simplification's decimation, VTK), so threads cannot
overlap them; a forked child can. :func:`start` forks a child that computes
``fn(*args)`` and sends the result back through a pipe; :meth:`Job.result` waits for it.
The child gets a copy of the caller's memory (copy-on-write, nothing is pickled on the
way in) and runs the very same code on the very same data, so the result is
bit-identical to computing it in the caller.

Anything going wrong in the child (an exception, a crash, a child that does not answer
within ``timeout_s``) makes :meth:`Job.result` compute ``fn(*args)`` in the caller
instead, so errors are raised there, as without the child. Where forking is not safe or
not available (not Linux, ``CRANIOSIM_FORK=0`` in the environment, or another Python
thread alive in the caller -- a Dask worker, a server -- which could hold a lock the child
would need) :func:`start` computes in the caller right away. Because no other Python
thread is alive at the fork, no lock is left held in the child by a thread that did not
come along: the child may import modules and start threads of its own. The model build's children run
numpy, VTK (its SMP backend here is sequential), fast-simplification and scipy's sparse
graphs, imported before forking; the picture child (:class:`craniosim.report.PictureWorker`)
imports VTK's rendering and runs its PNG-encoding thread and Mesa's rendering threads.
A child writes no files (it sends its result back) and exits with ``os._exit`` (no
``atexit`` handlers, no flushing of the caller's buffers).
"""

from __future__ import annotations

import os
import pickle
import select
import sys
import threading
import time
import warnings
from typing import Any, Callable

__all__ = ["Job", "fork_enabled", "import_meanwhile", "start", "wait_imports"]

#: Threads of :func:`import_meanwhile` not joined yet.
_importers: list[threading.Thread] = []


def import_meanwhile(*modules: str) -> threading.Thread:
    """Import modules in a background thread while the caller computes.

    Loading a module holds Python's global interpreter lock, but the big numpy and ITK
    operations of the caller release it, so on two cores the imports cost the caller
    (almost) nothing. Meanwhile the switch interval is 1 ms (the caller gets the lock back
    soon after each of its operations), restored when the thread ends. :func:`start`
    waits for the thread before forking (no fork while it lives); :func:`fork_enabled`
    does not count it. A module that fails to import is left alone: importing it where
    it is used raises the error there.

    Parameters
    ----------
    *modules : str
        Absolute module names.

    Returns
    -------
    threading.Thread
        The thread (already started).

    Examples
    --------
    >>> import_meanwhile("json", "no_such_module_here").join()
    >>> import sys; "json" in sys.modules
    True
    """
    import importlib

    interval = sys.getswitchinterval()

    def run() -> None:
        try:
            for name in modules:
                try:
                    importlib.import_module(name)
                except Exception:  # noqa: BLE001 - raised again where the module is used
                    pass
        finally:
            sys.setswitchinterval(interval)

    thread = threading.Thread(target=run, name="craniosim-import", daemon=True)
    sys.setswitchinterval(min(interval, 0.001))
    _importers.append(thread)
    thread.start()
    return thread


def wait_imports() -> None:
    """Wait for the threads of :func:`import_meanwhile`.

    Examples
    --------
    >>> wait_imports()
    """
    while _importers:
        _importers.pop().join()


def fork_enabled() -> bool:
    """Whether :func:`start` forks (Linux, ``CRANIOSIM_FORK`` is not ``0``, no other Python
    thread than those of :func:`import_meanwhile`, which :func:`start` waits for).

    Returns
    -------
    bool

    Examples
    --------
    >>> isinstance(fork_enabled(), bool)
    True
    """
    importing = sum(1 for t in _importers if t.is_alive())
    return (sys.platform.startswith("linux") and hasattr(os, "fork") and os.environ.get("CRANIOSIM_FORK", "1") != "0"
            and threading.active_count() - importing == 1)


class Job:
    """A computation running in a forked child (or already done in the caller).

    Use :func:`start` to make one.
    """

    def __init__(self, fn: Callable[..., Any], args: tuple, timeout_s: float) -> None:
        self._fn, self._args, self._timeout = fn, args, float(timeout_s)
        self._pid: int | None = None
        self._fd: int | None = None
        self._done = self._failed = False
        self._value: Any = None
        self.forked = False  #: whether a child computed (or is computing) the result

    def _launch(self) -> None:
        r, w = os.pipe()
        try:
            with warnings.catch_warnings():
                # Python >= 3.12 warns about forking a multi-threaded process (ITK's worker
                # threads); the child touches nothing those threads hold (module docstring)
                warnings.simplefilter("ignore", DeprecationWarning)
                pid = os.fork()
        except OSError:
            os.close(r)
            os.close(w)
            raise
        if pid == 0:  # the child
            code = 1
            try:
                os.close(r)
                data = pickle.dumps(self._fn(*self._args), protocol=pickle.HIGHEST_PROTOCOL)
                view = memoryview(data)
                while view:
                    view = view[os.write(w, view):]
                code = 0
            except BaseException:  # noqa: BLE001 - the caller recomputes and raises
                pass
            finally:
                os._exit(code)
        os.close(w)
        self._pid, self._fd, self.forked = pid, r, True

    def _collect(self) -> tuple[bool, Any]:
        """(True, value) from the child, or (False, None) when it failed or hung."""
        chunks, ok, deadline = [], False, time.monotonic() + self._timeout
        try:
            while True:
                left = deadline - time.monotonic()
                if left <= 0 or not select.select([self._fd], [], [], left)[0]:
                    break  # no answer in time
                chunk = os.read(self._fd, 1 << 20)
                if not chunk:
                    ok = True
                    break
                chunks.append(chunk)
        finally:
            self._reap(kill=not ok)
        if not ok:
            return False, None
        try:
            return True, pickle.loads(b"".join(chunks))
        except Exception:  # noqa: BLE001 - a child that died mid-write
            return False, None

    def _reap(self, kill: bool) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
        if self._pid is not None:
            pid, self._pid = self._pid, None
            if kill:
                try:
                    os.kill(pid, 9)
                except ProcessLookupError:
                    pass
            _, status = os.waitpid(pid, 0)
            if status != 0:
                self._failed = True

    def result(self) -> Any:
        """The value of ``fn(*args)``: the child's, or computed here if the child failed.

        Returns
        -------
        Any
        """
        if not self._done:
            value, ok = None, False
            if self._pid is not None:
                self._failed = False
                ok, value = self._collect()
                ok = ok and not self._failed
            if not ok:  # no child, or it failed: the same computation here
                value = self._fn(*self._args)
            self._value, self._done = value, True
            self._fn = self._args = None  # type: ignore[assignment]
        return self._value

    def ready(self, timeout_s: float) -> bool:
        """Wait at most ``timeout_s`` seconds for the child to finish its computation.

        Parameters
        ----------
        timeout_s : float
            Seconds to wait at most.

        Returns
        -------
        bool
            True when :meth:`result` will not wait for the computation (the child has
            begun to send its result back, has ended, or there is no child); False when
            it is still computing.

        Examples
        --------
        >>> job = start(sum, [1, 2, 3])
        >>> job.ready(10.0), job.result()
        (True, 6)
        """
        if self._done or self._fd is None:
            return True
        return bool(select.select([self._fd], [], [], max(float(timeout_s), 0.0))[0])

    def cancel(self) -> None:
        """Stop the child (if any) without waiting for its result."""
        self._reap(kill=True)
        self._done, self._fn, self._args = True, None, None  # type: ignore[assignment]

    def __del__(self) -> None:  # a job dropped on an error path: no child left behind
        try:
            self._reap(kill=True)
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass


def start(fn: Callable[..., Any], *args: Any, timeout_s: float = 300.0) -> Job:
    """Compute ``fn(*args)`` in a forked child; :meth:`Job.result` gives the value.

    Parameters
    ----------
    fn : callable
        A pure function (no side effects the caller needs); its result must pickle.
    *args
        Its arguments (the child sees them as they are now: do not change them before
        :meth:`Job.result`).
    timeout_s : float
        Seconds :meth:`Job.result` waits for the child before computing in the caller.

    Returns
    -------
    Job

    Examples
    --------
    >>> job = start(sum, [1, 2, 3])
    >>> job.result()
    6
    """
    job = Job(fn, args, timeout_s)
    wait_imports()  # no fork while an import thread lives
    if fork_enabled():
        try:
            job._launch()
        except OSError:  # no processes left, no memory to fork: compute in the caller
            job.forked = False
    return job
