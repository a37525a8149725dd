"""Run pure computations in a forked child process while the caller goes on.

The model build spends most of its time in single-threaded libraries that hold Python's
global interpreter lock (fast-simplification's decimation, VTK), so threads cannot
overlap them; a forked child can. :func:`start` forks a child that computes
``fn(*args)`` and sends the result back (pickled into an anonymous in-memory file whose
descriptor goes through a socket, so the child never waits for the caller to read);
:meth:`Job.result` waits for it. The child gets a copy of the caller's memory
(copy-on-write, nothing is pickled on the way in) and runs the very same code on the
very same data, so the result is bit-identical to computing it in the caller. Just
before each fork the caller's free heap pages go back to the kernel
(:func:`craniosim.heap.release_free`), so that neither side copies them page by page
when it allocates in them next. A child started with ``keep`` then takes more work, in
order (:meth:`Job.then`, whose function and arguments are pickled on the way in): its
heap, faulted in by the first computation, serves the next, which in a new child would
fault every page in again.

Anything going wrong in the child (an exception, a crash, a child that does not answer
within ``timeout_s``) makes :meth:`Job.result` compute ``fn(*args)`` in the caller
instead, so errors are raised there, as without the child. Where forking is not safe or
not available (not Linux, ``CRANIOSIM_FORK=0`` in the environment, or another Python
thread alive in the caller -- a Dask worker, a server -- which could hold a lock the child
would need) :func:`start` computes in the caller right away. Because no other Python
thread is alive at the fork, no lock is left held in the child by a thread that did not
come along: the child may import modules and start threads of its own. The model build's child runs
numpy, VTK (its SMP backend here is sequential), fast-simplification and scipy's sparse
graphs, imported before forking; the picture child (:class:`craniosim.report.PictureWorker`)
imports VTK's rendering and runs its PNG-encoding thread and Mesa's rendering threads.
A child writes no files of the caller's (its result goes back through the anonymous
file, or an unnamed temporary file where memfd is refused) and exits with ``os._exit``
(no ``atexit`` handlers, no flushing of the caller's buffers). A child that has answered
everything and takes no more work ends by itself; the caller reaps it without waiting
while the kernel takes its memory back (:func:`reap_ended`; :meth:`Job.cancel` waits).
"""

from __future__ import annotations

import atexit
import os
import pickle
import select
import socket
import sys
import threading
import time
import warnings
from typing import Any, Callable

__all__ = ["Job", "fork_enabled", "import_meanwhile", "reap_ended", "start", "wait_imports"]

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


def _payload(value: Any) -> tuple[int, int]:
    """``value`` pickled into an anonymous in-memory file: (its descriptor, its length)."""
    data = pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL)
    try:
        fd = os.memfd_create("craniosim", getattr(os, "MFD_CLOEXEC", 0))
    except (AttributeError, OSError):  # no memfd here (or refused): an unnamed temporary file
        import tempfile

        with tempfile.TemporaryFile() as f:
            fd = os.dup(f.fileno())
    try:
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view):]
    except BaseException:
        os.close(fd)
        raise
    return fd, len(data)


def _send(sock, value: Any) -> None:
    """Send ``value`` through ``sock``: 8 bytes of length and the descriptor of a file that
    holds it pickled, so the sender never waits for the receiver to read."""
    fd, n = _payload(value)
    try:
        socket.send_fds(sock, [n.to_bytes(8, "little")], [fd])
    finally:
        os.close(fd)


def _receive(sock) -> tuple[bool, Any]:
    """What :func:`_send` sent through ``sock``: (True, value), or (False, None) at its end
    (the other side closed it or died) or for a message that is not one of ours."""
    import mmap

    try:
        msg, fds, _, _ = socket.recv_fds(sock, 8, 1)
    except OSError:  # reset: the other side died with a message of ours unread
        return False, None
    try:
        if len(msg) != 8 or len(fds) != 1:
            return False, None
        n = int.from_bytes(msg, "little")
        if n == 0:
            return False, None
        with mmap.mmap(fds[0], n, access=mmap.ACCESS_READ) as data:
            return True, pickle.loads(data)
    except Exception:  # noqa: BLE001 - a file cut short, a value that does not load: no answer
        return False, None
    finally:
        for fd in fds:
            os.close(fd)


def _serve(sock, fn: Callable[..., Any], args: tuple, keep: bool) -> None:
    """The child's life: compute ``fn(*args)`` and send it back; with ``keep``, then compute
    each task (fn, args) the caller sends, in order, until it closes the socket."""
    _send(sock, fn(*args))
    while keep:
        ok, task = _receive(sock)
        if not ok:
            return
        fn, args = task
        _send(sock, fn(*args))


class _Child:
    """One forked child and the caller's end of the socket to it. Tasks go in and results
    come back in the order they were sent: the ``n``-th result (from 0, the child's first
    computation) answers the ``n``-th task. It refers to no job (no cycle: a dropped job's
    child ends as soon as no job refers to it)."""

    def __init__(self, pid: int, sock, keep: bool) -> None:
        self.pid: int | None = pid
        self.sock = sock
        self.keep = keep  # it takes more tasks (Job.then)
        self.sent = 1  # tasks given (the first one at the fork)
        self.got = 0  # results received
        self.values: dict[int, Any] = {}  # received, not yet taken by their job
        self.ended: int | None = None  # its pid once released (ending by itself), until reaped

    def submit(self, fn: Callable[..., Any], args: tuple) -> int | None:
        """Send a task (pickled): its number, or None when the child cannot take it."""
        if self.pid is None or not self.keep:
            return None
        try:
            _send(self.sock, (fn, args))
        except (OSError, pickle.PicklingError, TypeError, AttributeError):  # the child is gone, or a task
            return None  # that does not pickle
        self.sent += 1
        return self.sent - 1

    def _take_one(self, deadline: float) -> bool:
        """Receive the next result, waiting at most until ``deadline``; False (and the child
        stopped) when none came."""
        left = deadline - time.monotonic()
        if left > 0 and select.select([self.sock], [], [], left)[0]:
            ok, value = _receive(self.sock)
            if ok:
                self.values[self.got] = value
                self.got += 1
                return True
        self.stop()  # no answer in time, or the child failed
        return False

    def deliver(self, n: int, deadline: float) -> tuple[bool, Any]:
        """(True, the ``n``-th result), receiving the ones before it meanwhile, or (False,
        None) when the child failed or did not answer by ``deadline`` (it is stopped)."""
        while self.got <= n:
            if self.pid is None or not self._take_one(deadline):
                return False, None
        return (True, self.values.pop(n)) if n in self.values else (False, None)

    def pending(self, n: int, timeout_s: float) -> bool:
        """Whether the ``n``-th result is still being computed after at most ``timeout_s``
        seconds (results that arrive meanwhile are received)."""
        deadline = time.monotonic() + max(float(timeout_s), 0.0)
        while self.pid is not None and self.got <= n:
            if not select.select([self.sock], [], [], max(deadline - time.monotonic(), 0.0))[0]:
                return True
            self._take_one(time.monotonic() + 60.0)  # its message is there: received now
        return False

    def close(self) -> None:
        """No more tasks: the child ends by itself once it has sent the results of those
        it has (the socket stays open for them)."""
        if self.keep and self.sock is not None:
            try:
                self.sock.shutdown(socket.SHUT_WR)
            except OSError:  # gone already
                pass
        self.keep = False

    @property
    def finished(self) -> bool:
        """Whether every task's result has arrived and no more tasks can come: the child
        ends (or has ended) by itself."""
        return self.pid is not None and not self.keep and self.got == self.sent

    def release(self) -> None:
        """For a :attr:`finished` child: let it end by itself, reaped now if it has ended,
        else later (:func:`reap_ended`), so that the caller does not wait while the
        kernel takes its memory back (tens of milliseconds for a few hundred MB)."""
        if self.sock is not None:
            self.sock.close()
            self.sock = None
        if self.pid is not None:
            self.ended, self.pid = self.pid, None
            _ending.append(self.ended)
        reap_ended()

    def stop(self, wait: bool = True) -> None:
        """End the child (killed where it still computes or waits for tasks) and reap it,
        with ``wait`` also where it ends by itself (:meth:`release`; else that one is
        reaped later); results not received by then are computed in the caller."""
        if self.finished:
            self.release()
        if wait and self.ended is not None:
            ended, self.ended = self.ended, None
            if ended in _ending and _reaped(ended, block=True):
                _ending.remove(ended)
        if self.sock is not None:
            self.sock.close()
            self.sock = None
        if self.pid is not None:
            pid, self.pid = self.pid, None
            try:
                os.kill(pid, 9)
            except ProcessLookupError:
                pass
            os.waitpid(pid, 0)

    def __del__(self) -> None:  # its jobs dropped on an error path: no child left behind
        try:
            self.stop(wait=False)
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass


#: Children that have answered everything and end by themselves, not reaped yet.
_ending: list[int] = []


def reap_ended(block: bool = False) -> None:
    """Reap the children that answered everything and end by themselves (:meth:`Job.close`,
    or a job's child once its result is taken): those that have ended, or with ``block``
    all of them, waiting for those still ending (the command line does before it exits;
    otherwise at the interpreter's exit).

    Parameters
    ----------
    block : bool
        Wait for every such child.

    Examples
    --------
    >>> start(sum, [1]).result()
    1
    >>> reap_ended(block=True)
    """
    for pid in list(_ending):
        if _reaped(pid, block):
            _ending.remove(pid)


def _reaped(pid: int, block: bool) -> bool:
    """Reap child ``pid`` (``block``: waiting for it to end); whether it is gone."""
    try:
        return os.waitpid(pid, 0 if block else os.WNOHANG)[0] != 0
    except ChildProcessError:  # not ours (a forked child's copy of the list) or reaped already
        return True


atexit.register(reap_ended, True)


class Job:
    """A computation running in a forked child (or already done in the caller).

    Use :func:`start` to make one, and :meth:`then` for the next in the same child.
    """

    def __init__(self, fn: Callable[..., Any], args: tuple, timeout_s: float) -> None:
        self._fn, self._args, self._timeout = fn, args, float(timeout_s)
        self._child: _Child | None = None
        self._n = 0  # which of the child's results is this job's
        self._done = False
        self._value: Any = None
        self.forked = False  #: whether a child computed (or is computing) the result

    @property
    def pid(self) -> int | None:
        """The process id of the child computing this job (and the jobs :meth:`then` sent
        to it), while it runs; None for a job computed in the caller or a child that ended.

        Examples
        --------
        >>> job = start(sum, [1, 2], keep=True)
        >>> follower = job.then(sum, [3])
        >>> follower.pid == job.pid, follower.result(), job.result()
        (True, 3, 3)
        >>> job.cancel()
        """
        return self._child.pid if self._child is not None else None

    def _launch(self, keep: bool) -> None:
        from .heap import release_free

        ours, theirs = socket.socketpair()
        try:
            release_free()  # the heap's free pages are not shared with the child (craniosim.heap)
            with warnings.catch_warnings():
                # Python >= 3.12 warns about forking a multi-threaded process (ITK's worker
                # threads); the child touches nothing those threads hold (module docstring)
                warnings.simplefilter("ignore", DeprecationWarning)
                pid = os.fork()
        except OSError:
            ours.close()
            theirs.close()
            raise
        if pid == 0:  # the child
            code = 1
            try:
                ours.close()
                _serve(theirs, self._fn, self._args, keep)
                code = 0
            except BaseException:  # noqa: BLE001 - the caller recomputes and raises
                pass
            finally:
                os._exit(code)
        theirs.close()
        self._child, self.forked = _Child(pid, ours, keep), True

    def result(self) -> Any:
        """The value of ``fn(*args)``: the child's, or computed here if the child failed.

        Returns
        -------
        Any
        """
        if not self._done:
            ok, value = False, None
            child = self._child
            if child is not None:
                ok, value = child.deliver(self._n, time.monotonic() + self._timeout)
                if child.finished:
                    child.release()  # it has answered everything and takes no more tasks: it ends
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
            True when :meth:`result` will not wait for the computation (the child's result
            has arrived, the child has ended, or there is no child); False when it is still
            computing (this job's work or the work sent to its child before it).

        Examples
        --------
        >>> job = start(sum, [1, 2, 3])
        >>> job.ready(10.0), job.result()
        (True, 6)
        """
        if self._done or self._child is None:
            return True
        return not self._child.pending(self._n, timeout_s)

    def then(self, fn: Callable[..., Any], *args: Any, timeout_s: float = 300.0) -> "Job":
        """Compute ``fn(*args)`` next in this job's child, once the work sent to it before is done.

        The child's memory (its heap, faulted in by the earlier work) serves the next
        computation, so a big one starts with fewer fresh pages than in a new child, and
        nothing waits for a fork. ``fn`` and ``args`` are pickled on the way in (``fn`` by
        name). Where this job has no child that takes more work (not started with
        ``keep``, collected already, ended, failed, or a task that does not pickle) the
        job is made as :func:`start` makes one.

        Parameters
        ----------
        fn : callable
            A pure function importable by name; its result must pickle.
        *args
            Its arguments (pickled now).
        timeout_s : float
            Seconds :meth:`result` of the new job waits for it (and for the work sent
            before it) before computing in the caller.

        Returns
        -------
        Job

        Examples
        --------
        >>> first = start(sum, [1, 2, 3], keep=True)
        >>> second = first.then(max, [4, 5])
        >>> first.result(), second.result(), second.forked == first.forked
        (6, 5, True)
        >>> second.cancel()  # no more work: the child ends
        """
        child = self._child
        n = child.submit(fn, args) if child is not None else None
        if n is None:
            return start(fn, *args, timeout_s=timeout_s)
        job = Job(fn, args, timeout_s)
        job._child, job._n, job.forked = child, n, True
        return job

    def close(self) -> None:
        """No more work for this job's child (:meth:`then`): it ends by itself once the work
        sent to it is done (its results still arrive), without waiting for the caller.

        Examples
        --------
        >>> first = start(sum, [1, 2], keep=True)
        >>> last = first.then(sum, [3, 4])
        >>> first.close()
        >>> first.then(sum, [5]).result(), last.result(), first.result()  # the first: a new child's
        (5, 7, 3)
        """
        if self._child is not None:
            self._child.close()

    def cancel(self) -> None:
        """Stop the child (if any) without waiting for its result, and reap it (also one
        that ends by itself after answering); the results of other jobs in the same child
        (:meth:`then`) not received by then are computed in the caller."""
        if self._child is not None:
            self._child.stop()
        self._done, self._child, self._fn, self._args = True, None, None, None  # type: ignore[assignment]


def start(fn: Callable[..., Any], *args: Any, timeout_s: float = 300.0, keep: bool = False) -> Job:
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
    keep : bool
        The child stays when it has answered, for the work :meth:`Job.then` sends it,
        until :meth:`Job.cancel` (or until the job and its followers are dropped).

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
            job._launch(keep)
        except OSError:  # no processes left, no memory to fork: compute in the caller
            job.forked = False
    return job
