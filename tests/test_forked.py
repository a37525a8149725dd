"""craniosim.forked: a computation in a forked child, the same answer as in the caller."""

import os
import threading
import time

import numpy as np
import pytest

from craniosim import forked

PARENT = os.getpid()


def _heavy(n: int) -> np.ndarray:
    rng = np.random.default_rng(n)
    a = rng.standard_normal((200, 200))
    return np.linalg.eigvalsh(a @ a.T)


def _crash_in_child(x: float) -> float:
    if os.getpid() != PARENT:
        os._exit(3)
    return 2.0 * x


def _hang_in_child(x: float) -> float:
    if os.getpid() != PARENT:
        time.sleep(60)
    return x + 1.0


def _fails(x: float) -> float:
    raise ValueError(f"bad {x}")


def _pid() -> int:
    return os.getpid()


needs_fork = pytest.mark.skipif(not forked.fork_enabled(), reason="no fork here")


@pytest.fixture(autouse=True)
def _single_threaded():
    """The fork tests need the caller alone: a thread left by an earlier test (a Dask
    cluster's) switches forking off by design (:func:`craniosim.forked.fork_enabled`)."""
    if threading.active_count() > 1:
        pytest.skip(f"{threading.active_count() - 1} other thread(s) alive: forking is off by design")


@needs_fork
def test_child_computes_and_matches_the_caller_bit_for_bit():
    job = forked.start(_heavy, 7)
    assert job.forked
    assert np.array_equal(job.result(), _heavy(7))
    assert job.result() is job.result()  # collected once


@needs_fork
def test_the_child_is_another_process():
    assert forked.start(_pid).result() != os.getpid()


@needs_fork
def test_a_crashed_child_is_recomputed_in_the_caller():
    job = forked.start(_crash_in_child, 4.0)
    assert job.forked and job.result() == 8.0


@needs_fork
def test_a_hung_child_is_killed_and_recomputed():
    t = time.perf_counter()
    job = forked.start(_hang_in_child, 1.0, timeout_s=0.5)
    assert job.result() == 2.0
    assert time.perf_counter() - t < 10.0


def test_an_error_is_raised_in_the_caller_with_its_message():
    job = forked.start(_fails, 3)
    with pytest.raises(ValueError, match="bad 3"):
        job.result()


@needs_fork
def test_cancel_leaves_no_child(monkeypatch):
    job = forked.start(_hang_in_child, 1.0)
    pid = job._pid
    job.cancel()
    with pytest.raises(ChildProcessError):
        os.waitpid(pid, os.WNOHANG)  # reaped: not our child any more


def test_switched_off_computes_in_the_caller(monkeypatch):
    monkeypatch.setenv("CRANIOSIM_FORK", "0")
    assert not forked.fork_enabled()
    job = forked.start(_pid)
    assert not job.forked and job.result() == os.getpid()


@pytest.mark.skipif(not forked.fork_enabled(), reason="no fork here")
def test_no_fork_while_another_thread_is_alive():
    """A forked child could need a lock another thread holds: with one alive, compute here."""
    stop = threading.Event()
    t = threading.Thread(target=stop.wait)
    t.start()
    try:
        assert not forked.fork_enabled()
        job = forked.start(_pid)
        assert not job.forked and job.result() == os.getpid()
    finally:
        stop.set()
        t.join()
    assert forked.fork_enabled()


@needs_fork
def test_start_waits_for_the_import_thread_then_forks(tmp_path, monkeypatch):
    """An import_meanwhile thread does not switch forking off: start() joins it first, so
    the child is forked with no other thread alive, and the module is imported."""
    import sys

    (tmp_path / "craniosim_slow_module_a.py").write_text("import time\ntime.sleep(0.5)\nVALUE = 7\n")
    (tmp_path / "craniosim_broken_module_b.py").write_text("raise ImportError('broken on purpose')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    interval = sys.getswitchinterval()
    thread = forked.import_meanwhile("craniosim_broken_module_b", "craniosim_slow_module_a")
    try:
        assert thread.is_alive() and threading.active_count() == 2
        assert sys.getswitchinterval() <= 0.001
        assert forked.fork_enabled()  # the import thread is not counted ...
        job = forked.start(_pid)  # ... because start() waits for it
        assert not thread.is_alive() and job.forked and job.result() != os.getpid()
        assert sys.modules["craniosim_slow_module_a"].VALUE == 7
        assert "craniosim_broken_module_b" not in sys.modules  # its error is left for the user
        assert sys.getswitchinterval() == interval  # restored when the thread ended
    finally:
        forked.wait_imports()
        sys.modules.pop("craniosim_slow_module_a", None)


def test_build_model_leaves_no_import_thread_behind():
    """build_model loads the surfaces' libraries in a thread during the head mask and joins
    it, on success and on a refused input alike."""
    from craniosim.errors import InputError
    from craniosim.phantom import make_phantom
    from craniosim.pipeline import build_model
    from craniosim.volume import Volume

    build_model(make_phantom(spacing=4.0).volume, skin_faces=1000, bone_faces=2000, cephalometry=False)
    assert threading.active_count() == 1 and not forked._importers
    air = Volume(np.full((10, 10, 10), -1000.0, np.float32), [1, 1, 1], [0, 0, 0], np.eye(3))
    with pytest.raises(InputError):
        build_model(air)
    assert threading.active_count() == 1 and not forked._importers
