"""Where the build's big arrays get their memory: glibc's heap, kept while a CT is read and a model built.

glibc serves every block above 32 MiB (a head CT's volume and masks, ITK's label images,
80-250 MB each) with a fresh ``mmap`` and gives it back with ``munmap`` when it is freed,
so each such block is faulted in page by page again, zeroed, and unmapped (which flushes
every core's address cache). The build frees and allocates such blocks dozens of times:
on vhf that was more than a second of system time, most of it on the build's critical
path. :func:`kept_heap` serves them from the heap instead and keeps the freed pages for
the next block, for as long as it is entered (:func:`craniosim.volume.load_ct`,
:func:`craniosim.pipeline.build_model`). Elsewhere than glibc on Linux it changes nothing.

A fork shares every page of the caller with the child until one of them writes it; the
writer then gets a copy, 4 KiB at a time, even of a 2 MiB huge page (numpy asks for huge
pages for its big arrays). The heap's free blocks are where both sides allocate next, so
after a fork every page of them that either side reused was copied page by page.
:func:`release_free` gives the free pages back to the kernel just before a fork
(:func:`craniosim.forked.start` calls it): each side then gets fresh zeroed pages for what
it uses, huge ones where numpy asked for them. Measured: the caller's next 64 MiB array
while a child lives, 16 400 page faults (0.058 s) from the kept heap, 600 (0.009 s) after
releasing it; in ``craniosim build`` of ``vhf_head_ct.nrrd``, 0.2 s less wall time
(README, "Benchmarks").
"""

from __future__ import annotations

import contextlib
import functools
import threading

__all__ = ["kept_heap", "release_free"]

#: glibc's ``mallopt`` parameters (malloc.h).
_M_TRIM_THRESHOLD, _M_MMAP_MAX = -1, -4
#: glibc's defaults for them (bytes; blocks).
_TRIM_DEFAULT, _MMAP_MAX_DEFAULT = 128 * 1024, 65536
#: How many :func:`kept_heap` contexts are open (threads, nesting), under its lock: the
#: first to enter sets the options, the last to leave restores the defaults.
_open = [0]
_lock = threading.Lock()


@functools.lru_cache(maxsize=1)
def _glibc():
    """The C library through ctypes where it is glibc (``mallopt``, ``malloc_trim``), else None."""
    import ctypes
    import os
    import sys

    try:
        if not sys.platform.startswith("linux") or not os.confstr("CS_GNU_LIBC_VERSION").startswith("glibc"):
            return None
    except (ValueError, OSError, AttributeError):  # no such name here: not glibc
        return None
    try:
        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
        libc.malloc_trim.argtypes = [ctypes.c_size_t]
        return libc
    except (OSError, AttributeError):
        return None


@contextlib.contextmanager
def kept_heap():
    """Inside, big blocks come from the C heap and freed ones stay there for the next.

    Inside this context (glibc on Linux only; elsewhere nothing changes; see the module
    notes) blocks come from the heap (``M_MMAP_MAX`` 0) and the heap is
    not trimmed (``M_TRIM_THRESHOLD`` 2 GiB), so a freed block's pages serve the next one.
    Afterwards glibc's defaults are back: what the heap holds serves later blocks, a fresh
    big block is mmapped again, and the heap's free top is trimmed at the next free there,
    as usual. Results do not depend on it, only where the memory comes from (tested: a
    build with and without it). Process-wide and counted: contexts nested or open in
    several threads at once share it, and the defaults come back when the last one ends.

    Yields
    ------
    None

    Examples
    --------
    >>> with kept_heap():
    ...     a = bytearray(1 << 26)
    >>> len(a)
    67108864
    """
    libc = _glibc()
    if libc is None:
        yield
        return
    with _lock:
        _open[0] += 1
        if _open[0] == 1:
            libc.mallopt(_M_MMAP_MAX, 0)
            libc.mallopt(_M_TRIM_THRESHOLD, 2**31 - 1)
    try:
        yield
    finally:
        with _lock:
            _open[0] -= 1
            if _open[0] == 0:
                libc.mallopt(_M_MMAP_MAX, _MMAP_MAX_DEFAULT)
                libc.mallopt(_M_TRIM_THRESHOLD, _TRIM_DEFAULT)


def release_free() -> bool:
    """Give the heap's free pages back to the kernel (glibc's ``malloc_trim(0)``).

    Called before a fork (see the module notes): the free pages would otherwise be shared
    with the child, and whichever side reuses them first copies them. Blocks in use are
    untouched, and a later allocation gets zero-filled pages as from a fresh heap. Elsewhere
    than glibc on Linux it does nothing.

    Returns
    -------
    bool
        Whether any memory was given back.

    Examples
    --------
    >>> with kept_heap():
    ...     block = bytearray(1 << 26)  # 64 MiB from the heap, written (zeroed)
    ...     del block  # freed: kept in the heap
    ...     given_back = release_free()
    >>> given_back or _glibc() is None
    True
    """
    libc = _glibc()
    if libc is None:
        return False
    return bool(libc.malloc_trim(0))
