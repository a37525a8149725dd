"""The NRRD loader's gzip check by the stream's trailer (craniosim.volume._decoded_matches)."""

from __future__ import annotations

import gzip

import numpy as np
import pytest

from craniosim import volume as V
from craniosim.errors import InputError
from craniosim.phantom import make_phantom


@pytest.fixture(scope="module")
def small():
    return make_phantom(spacing=4.0).volume


def _split_members(path, out):
    """The same NRRD with its gzip stream cut into two gzip members (valid, but the last
    trailer covers only the second half)."""
    data = path.read_bytes()
    cut = data.index(b"\n\n") + 2
    raw = gzip.decompress(data[cut:])
    half = len(raw) // 2
    out.write_bytes(data[:cut] + gzip.compress(raw[:half]) + gzip.compress(raw[half:]))
    return out


def test_trailer_check_skips_the_second_inflate(small, tmp_path, monkeypatch):
    path = V.save_volume(small, tmp_path / "ct.nrrd")
    calls = []
    real = V._inflate
    monkeypatch.setattr(V, "_inflate", lambda *a, **k: calls.append(a) or real(*a, **k))
    vol = V.load_ct(path)
    assert calls == []  # the trailer matched what ITK decoded: no inflate of our own
    assert np.array_equal(vol.hu, small.hu.astype(np.int16).astype(np.float32))


def test_other_streams_fall_back_to_the_full_check(small, tmp_path, monkeypatch):
    path = V.save_volume(small, tmp_path / "ct.nrrd")
    two = _split_members(path, tmp_path / "two.nrrd")
    calls = []
    real = V._inflate
    monkeypatch.setattr(V, "_inflate", lambda *a, **k: calls.append(a) or real(*a, **k))
    a, b = V.load_ct(path), V.load_ct(two)
    assert len(calls) == 1  # two members: the trailer does not match, the stream is inflated and passes
    assert np.array_equal(a.hu, b.hu)
    bad = bytearray(path.read_bytes())
    bad[-7] ^= 0x10  # the recorded CRC-32
    (tmp_path / "crc.nrrd").write_bytes(bytes(bad))
    with pytest.raises(InputError, match="crc.nrrd: corrupt gzip-compressed voxel data") as e:
        V.load_ct(tmp_path / "crc.nrrd")
    assert "\n" not in str(e.value)
    padded = tmp_path / "pad.nrrd"
    padded.write_bytes(path.read_bytes() + b"\x00" * 16)  # zero padding after the stream is accepted, as before
    assert np.array_equal(V.load_ct(padded).hu, a.hu)
    junk = tmp_path / "junk.nrrd"
    junk.write_bytes(path.read_bytes() + b"junk")
    with pytest.raises(InputError, match="data after the end"):
        V.load_ct(junk)
