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
    pid = job._child.pid
    job.cancel()
    with pytest.raises(ChildProcessError):
        os.waitpid(pid, os.WNOHANG)  # reaped: not our child any more


def _touch_faults(nbytes: int) -> int:
    """Minor page faults of writing ``nbytes`` of C memory (malloc, memset, free)."""
    import ctypes
    import resource

    libc = ctypes.CDLL("libc.so.6")
    libc.malloc.restype, libc.malloc.argtypes = ctypes.c_void_p, [ctypes.c_size_t]
    libc.free.argtypes = [ctypes.c_void_p]
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    p = libc.malloc(nbytes)
    ctypes.memset(p, 1, nbytes)
    libc.free(p)
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before


@needs_fork
def test_then_runs_in_the_same_child_in_order():
    first = forked.start(_heavy, 3, keep=True)
    second = first.then(_pid)
    third = second.then(_heavy, 4)  # any job of the child takes more work
    assert first.forked and second.forked and third.forked
    assert np.array_equal(third.result(), _heavy(4))  # collected out of order: the earlier ones wait
    assert second.result() == first._child.pid != os.getpid()
    assert np.array_equal(first.result(), _heavy(3))
    assert first.then(_pid).result() == second.result()  # still there after its results were taken
    pid = first._child.pid
    first.cancel()
    with pytest.raises(ChildProcessError):
        os.waitpid(pid, os.WNOHANG)
    assert third.then(_pid).result() not in (pid, os.getpid())  # ended: a new child, as start() makes


@pytest.mark.skipif(not forked.fork_enabled() or not os.path.exists("/proc/self/stat"), reason="no fork here")
def test_then_reuses_the_childs_faulted_memory():
    """The point of then(): the second computation's memory is the first's, not fresh pages
    (with the build's heap settings, which the children inherit: craniosim.heap)."""
    from craniosim.heap import kept_heap

    n = 64 << 20
    with kept_heap():
        first = forked.start(_touch_faults, n, keep=True)
        second = first.then(_touch_faults, n)
        fresh = forked.start(_touch_faults, n)
        faults_first, faults_second, faults_fresh = first.result(), second.result(), fresh.result()
    first.cancel()
    counts = (faults_first, faults_second, faults_fresh)
    assert faults_first > 0.5 * n / 4096 and faults_fresh > 0.5 * n / 4096, counts  # about one per 4 KiB page
    assert faults_second < 0.05 * faults_first, counts


def _huge_pages_on() -> bool:
    """Whether the kernel gives huge pages where numpy asks for them (madvise or always)."""
    try:
        with open("/sys/kernel/mm/transparent_hugepage/enabled") as f:
            return "[never]" not in f.read()
    except OSError:
        return False


def _huge_kib() -> int:
    """This process's memory in transparent huge pages (AnonHugePages, KiB); -1: unknown."""
    try:
        with open("/proc/self/smaps_rollup") as f:
            for line in f:
                if line.startswith("AnonHugePages:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return -1


def _faults_reusing_a_freed_block_while_a_child_lives(monkeypatch, release: bool) -> tuple[int, int]:
    """Page faults of the caller's next 64 MiB array, the heap holding a freed block of that
    size when a child was forked (and still lives): with ``release`` as forked.start does it
    (craniosim.heap.release_free), else with the freed pages kept and so shared with the child.
    Also the KiB of huge pages the array got (-1: unknown)."""
    import resource

    from craniosim import heap

    if not release:
        monkeypatch.setattr(heap, "release_free", lambda: False)
    n = 64 << 20
    with heap.kept_heap():
        freed = np.ones(n, dtype=np.uint8)
        del freed
        child = forked.start(time.sleep, 2.0)
        huge_before = _huge_kib()
        before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        again = np.ones(n, dtype=np.uint8)
        faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before
        huge = _huge_kib() - huge_before if huge_before >= 0 else -1
        alive = child.pid is not None and not child.ready(0.0)
        child.cancel()
    del again
    monkeypatch.undo()
    assert alive, "the child ended before the caller reused the block"
    return faults, huge


@needs_fork
@pytest.mark.skipif(not _huge_pages_on(), reason="no transparent huge pages here")
def test_a_fork_does_not_make_the_caller_copy_its_free_heap_page_by_page(monkeypatch):
    """Pages shared with a child are copied 4 KiB at a time by whichever side writes them
    first, even huge ones; the free pages released before the fork come back as fresh huge
    pages (about 600 faults for 64 MiB here, against 16 400 kept)."""
    kept, _ = _faults_reusing_a_freed_block_while_a_child_lives(monkeypatch, release=False)
    released, huge = _faults_reusing_a_freed_block_while_a_child_lives(monkeypatch, release=True)
    assert kept > 0.75 * (64 << 20) / 4096, (kept, released)  # one per 4 KiB page
    if 0 <= huge < 32 << 10:  # fresh pages, but the kernel had no huge ones to give (fragmented memory)
        pytest.skip(f"the kernel gave {huge} KiB of huge pages for the 64 MiB array")
    assert released < 0.25 * kept, (kept, released, huge)


@needs_fork
def test_then_without_keep_or_pickling_is_started_anew():
    once = forked.start(_pid)
    pid = once._child.pid
    nxt = once.then(_pid)  # the first child answers and ends: a new one
    assert nxt.forked and nxt.result() not in (pid, os.getpid()) and once.result() == pid
    kept = forked.start(_pid, keep=True)
    local = kept.then(lambda: os.getpid())  # does not pickle: forked anew (copy-on-write)
    assert local.forked and local.result() not in (kept.result(), os.getpid())
    kept.cancel()


@needs_fork
def test_then_a_failed_follower_is_recomputed_and_the_rest_kept():
    first = forked.start(_heavy, 5, keep=True)
    crash = first.then(_crash_in_child, 2.0)
    after = crash.then(_pid)
    assert crash.result() == 4.0  # the child died on it: computed here
    assert np.array_equal(first.result(), _heavy(5))  # received before the crash
    assert after.result() == os.getpid()  # sent to the dead child: computed here
    failing = forked.start(_pid, keep=True).then(_fails, 7)
    with pytest.raises(ValueError, match="bad 7"):
        failing.result()


def _ended(pid: int, within_s: float = 10.0) -> bool:
    """Whether process ``pid`` has ended (a zombie, or reaped) within ``within_s`` seconds."""
    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline:
        try:
            with open(f"/proc/{pid}/stat") as f:
                if f.read().rsplit(")", 1)[1].split()[0] == "Z":
                    return True
        except FileNotFoundError:
            return True
        time.sleep(0.01)
    return False


@pytest.mark.skipif(not forked.fork_enabled() or not os.path.exists("/proc/self/stat"), reason="no fork here")
def test_close_lets_the_child_end_by_itself():
    first = forked.start(_pid, keep=True)
    last = first.then(_heavy, 2)
    first.close()  # no more work
    pid = first._child.pid
    assert _ended(pid)  # without cancel: it ends once its work is done ...
    assert np.array_equal(last.result(), _heavy(2)) and first.result() == pid  # ... and its results arrive
    again = first.then(_pid)  # closed: a new child
    assert again.forked and again.result() not in (pid, os.getpid())
    forked.reap_ended(block=True)
    with pytest.raises(ChildProcessError):
        os.waitpid(pid, os.WNOHANG)  # reaped
    assert not forked._ending


@needs_fork
def test_then_ready_and_a_dropped_chain_leaves_no_child():
    first = forked.start(_hang_in_child, 1.0, keep=True)
    second = first.then(_pid)
    assert not second.ready(0.2)  # the child still computes the first
    pid = first._child.pid
    del first, second  # no job refers to the child: it is stopped
    with pytest.raises(ChildProcessError):
        os.waitpid(pid, os.WNOHANG)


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


# --------------------------------------------------------------------------- the build's use of then()
# (here, not in test_surface: this file runs first, before any test leaves a thread that
# switches forking off, so these take the forked paths in every run)


def _skin_later(skin, delay_s: float):
    """A skin job's result, after ``delay_s`` seconds (a skin's child still at work)."""
    time.sleep(delay_s)
    return skin, {"contour_faces": 0}


@needs_fork
def test_the_skull_is_decimated_in_the_skins_child_when_the_skin_is_done(phantom, phantom_seg, phantom_surfaces):
    """Where the skin's child is done when the skull's contour is, the skull goes to it
    (Job.then), else to a child of its own: the same surfaces bit for bit either way."""
    from craniosim.surface import extract_surfaces, start_skin_surface

    box = tuple(slice(a, b) for a, b in phantom_seg.info["bbox_kji"])
    done = start_skin_surface(phantom.volume, phantom_seg.head[box], [s.start for s in box])
    assert done.forked and done.ready(300.0)
    busy = forked.start(_skin_later, phantom_surfaces.skin, 6.0, keep=True)  # still at work
    for job, where in ((done, "skin's child"), (busy, "child")):
        surf = extract_surfaces(phantom.volume, phantom_seg, skin=job)
        assert surf.info["skull_decimated_in"] == where
        for a, b in ((surf.skin, phantom_surfaces.skin), (surf.bone, phantom_surfaces.bone)):
            assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
        assert np.array_equal(surf.bone_piece, phantom_surfaces.bone_piece)
        assert not job._child.keep  # told that no more work comes
    once = forked.start(_skin_later, phantom_surfaces.skin, 0.0)  # done, but takes no more work
    assert once.ready(60.0)
    assert extract_surfaces(phantom.volume, phantom_seg, skin=once).info["skull_decimated_in"] == "child"


@needs_fork
def test_a_skin_job_takes_no_more_work_once_the_surfaces_are_made():
    """With one bone piece the skull is decimated here: the skin's child is told that no
    work comes (it ends by itself once its skin is sent), not left waiting for a task."""
    from craniosim.phantom import make_phantom
    from craniosim.segment import segment
    from craniosim.surface import extract_surfaces, start_skin_surface

    vol = make_phantom(spacing=4.0).volume
    seg = segment(vol, find_mandible=False)  # one bone piece
    box = tuple(slice(a, b) for a, b in seg.info["bbox_kji"])
    job = start_skin_surface(vol, seg.head[box], [s.start for s in box], skin_faces=1000)
    assert job.forked
    surf = extract_surfaces(vol, seg, skin=job, skin_faces=1000, bone_faces=2000)
    assert surf.info["skull_decimated_in"] == "caller" and set(surf.bone_piece.tolist()) == {1}
    assert not job._child.keep and job._child.pid is None  # closed, answered, released
    job.cancel()
