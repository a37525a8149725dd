"""craniosim.heap: the heap policy of reading a CT and building a model changes where memory comes from, not results."""

import ctypes
import os

import numpy as np
import pytest

from craniosim import heap, pipeline

BIG = 64 << 20  # above glibc's largest mmap threshold (32 MiB): mmapped by default


class _MallInfo2(ctypes.Structure):
    _fields_ = [(name, ctypes.c_size_t) for name in
                ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks",
                 "keepcost")]


def _mmapped_blocks() -> int:
    """glibc's count of blocks served by mmap (mallinfo2().hblks)."""
    libc = heap._glibc()
    libc.mallinfo2.restype = _MallInfo2
    return int(libc.mallinfo2().hblks)


def _beyond_free(n: int) -> int:
    """At least ``n`` bytes and more than the heap's free chunks hold (mallinfo2().fordblks):
    a block no free chunk left by earlier tests can serve (else glibc serves it from there)."""
    libc = heap._glibc()
    libc.mallinfo2.restype = _MallInfo2
    return max(int(n), int(libc.mallinfo2().fordblks) + BIG)


@pytest.mark.skipif(heap._glibc() is None or not hasattr(heap._glibc(), "mallinfo2"),
                    reason="glibc >= 2.33 only")
def test_kept_heap_serves_big_blocks_from_the_heap_then_restores_the_defaults():
    before = _mmapped_blocks()
    outside = np.ones(_beyond_free(BIG), dtype=np.uint8)
    assert _mmapped_blocks() == before + 1  # glibc's default: a big block is mmapped
    del outside
    assert _mmapped_blocks() == before
    with heap.kept_heap():
        inside = np.ones(BIG, dtype=np.uint8)
        assert _mmapped_blocks() == before and int(inside.sum()) == BIG  # from the heap
        del inside
        again = np.ones(BIG, dtype=np.uint8)  # (the freed block's pages serve it)
        assert _mmapped_blocks() == before
        del again
    after = np.ones(_beyond_free(4 * BIG), dtype=np.uint8)  # more than the heap holds now
    assert _mmapped_blocks() == before + 1  # the defaults are back: a fresh big block is mmapped
    del after


def test_a_build_is_the_same_with_and_without_the_kept_heap(monkeypatch):
    """Reused heap memory is not zeroed as fresh pages are: a stage reading memory it did
    not write would differ. The phantom (2 mm voxels) builds to the same model either way."""
    from craniosim import make_phantom

    vol = make_phantom(spacing=2.0).volume
    kept = pipeline.build_model(vol, skin_faces=4000, bone_faces=8000)
    monkeypatch.setattr(heap, "_glibc", lambda: None)
    plain = pipeline.build_model(vol, skin_faces=4000, bone_faces=8000)
    for name in ("nodes", "springs", "spring_rest", "prisms", "thickness"):
        assert np.array_equal(getattr(kept, name), getattr(plain, name)), name
    assert np.array_equal(kept.skin.vertices, plain.skin.vertices)
    assert np.array_equal(kept.bone.vertices, plain.bone.vertices)


@pytest.mark.skipif(heap._glibc() is None or not hasattr(heap._glibc(), "mallinfo2"),
                    reason="glibc >= 2.33 only")
def test_nested_and_concurrent_contexts_keep_the_heap_until_the_last_one_ends():
    import threading

    before = _mmapped_blocks()
    entered, release = threading.Event(), threading.Event()

    def other():
        with heap.kept_heap():
            entered.set()
            release.wait(10)

    t = threading.Thread(target=other)
    with heap.kept_heap():
        t.start()
        assert entered.wait(10)
        with heap.kept_heap():  # nested
            pass
    # this thread's context ended, the other's is still open: big blocks still come from the heap
    inside = np.ones(BIG, dtype=np.uint8)
    assert _mmapped_blocks() == before
    del inside
    release.set()
    t.join(10)
    assert heap._open[0] == 0
    after = np.ones(_beyond_free(8 * BIG), dtype=np.uint8)
    assert _mmapped_blocks() == before + 1  # the last one ended: the defaults are back
    del after


def _resident_bytes() -> int:
    """This process's resident memory (/proc/self/statm)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


@pytest.mark.skipif(heap._glibc() is None or not os.path.exists("/proc/self/statm"), reason="glibc on Linux only")
def test_release_free_gives_the_free_pages_back_and_keeps_the_blocks_in_use():
    with heap.kept_heap():
        kept = np.full(BIG // 8, 7.0)  # in use: untouched by the release
        freed = np.ones(BIG, dtype=np.uint8)
        del freed  # kept in the heap (no munmap inside kept_heap)
        before = _resident_bytes()
        assert heap.release_free()
        after = _resident_bytes()
    assert before - after > 0.75 * BIG, (before, after)  # the freed block's pages went back
    assert float(kept.sum()) == 7.0 * (BIG // 8)


def test_release_free_does_nothing_without_glibc(monkeypatch):
    monkeypatch.setattr(heap, "_glibc", lambda: None)
    assert heap.release_free() is False
