"""Volume loading and saving: NIfTI / NRRD / MetaImage, sanity checks, bad input, CLI."""

from __future__ import annotations

import gzip

import numpy as np
import pytest
import SimpleITK as sitk

from craniosim.cli import main
from craniosim.errors import InputError
from craniosim.phantom import make_phantom
from craniosim.volume import Volume, load_ct, save_volume


@pytest.fixture(scope="module")
def small() -> Volume:
    """The phantom at 2 mm, given an oblique direction and anisotropic spacing."""
    v = make_phantom(spacing=2.0).volume
    c, s = np.cos(0.3), np.sin(0.3)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return Volume(hu=v.hu, spacing=(2.0, 2.1, 2.2), origin=(-80.0, -120.0, -130.0), direction=rot)


def _write(arr: np.ndarray, path, spacing=None) -> str:
    img = sitk.GetImageFromArray(arr, isVector=arr.ndim == 4 and arr.shape[-1] == 3)
    if spacing:
        img.SetSpacing(spacing)
    sitk.WriteImage(img, str(path))
    return str(path)


@pytest.mark.parametrize("suffix", [".nii", ".nii.gz", ".nrrd", ".mha"])
def test_save_load_round_trip(small, tmp_path, suffix):
    out = save_volume(small, tmp_path / f"sub/head{suffix}")
    assert out.exists() and [p.name for p in out.parent.iterdir()] == [out.name]  # no temp left
    v = load_ct(out)
    np.testing.assert_array_equal(v.hu, small.hu)
    assert v.hu.dtype == np.float32
    np.testing.assert_allclose(v.spacing, small.spacing, atol=1e-5)
    np.testing.assert_allclose(v.origin, small.origin, atol=1e-4)
    np.testing.assert_allclose(v.direction, small.direction, atol=1e-5)
    assert v.metadata["number_of_slices"] == str(small.hu.shape[0])
    # integer HU are stored as int16 (small files)
    assert sitk.ReadImage(str(out)).GetPixelID() == sitk.sitkInt16


def test_save_float_and_no_metadata(tmp_path):
    v = Volume(hu=np.linspace(-1000, 1000, 8000).reshape(20, 20, 20), spacing=(1, 1, 1), origin=(0, 0, 0),
               direction=np.eye(3), metadata={"patient_name": "Doe^Jane", "modality": "CT"})
    out = save_volume(v, tmp_path / "f.nrrd")
    img = sitk.ReadImage(str(out))
    assert img.GetPixelID() == sitk.sitkFloat32
    assert b"Doe" not in gzip.decompress(out.read_bytes().split(b"\n\n", 1)[1]) and b"Doe" not in out.read_bytes()
    np.testing.assert_allclose(load_ct(out).hu, v.hu, atol=1e-4)
    with pytest.raises(InputError, match="unsupported output type"):
        save_volume(v, tmp_path / "f.png")
    assert not (tmp_path / "f.png").exists()


def test_direction_and_origin_kept_for_flipped_axes(tmp_path):
    """Axes flipped to right/anterior (as RAS-ordered data): the same voxel lands at the same LPS place."""
    arr = np.zeros((30, 40, 50), np.int16) - 1000
    arr[10, 20, 30] = 1000
    arr[:5] = 40
    img = sitk.GetImageFromArray(arr)
    img.SetDirection((-1, 0, 0, 0, -1, 0, 0, 0, 1))  # i -> right, j -> anterior (RAS-like)
    img.SetOrigin((10.0, 20.0, 30.0))
    sitk.WriteImage(img, str(tmp_path / "ras.nii"))
    v = load_ct(tmp_path / "ras.nii")
    np.testing.assert_allclose(v.direction, np.diag([-1.0, -1.0, 1.0]))
    np.testing.assert_allclose(v.index_to_lps(np.array([[30, 20, 10]]))[0], [-20.0, 0.0, 40.0])


def test_real_volumes_load(vhf_path, headsq_path):
    v = load_ct(vhf_path)
    assert v.hu.shape == (234, 512, 512)
    np.testing.assert_allclose(v.spacing, [0.95, 0.95, 1.0], atol=1e-6)
    assert v.hu.min() < -900 and v.hu.max() > 1000
    h = load_ct(headsq_path)
    assert h.hu.shape == (93, 64, 64)
    np.testing.assert_allclose(h.spacing, [3.2, 3.2, 1.5], atol=1e-6)


def test_hu_sanity_check_and_rescale(tmp_path):
    ph = make_phantom(spacing=3.0).volume
    raw = (ph.hu + 1024).astype(np.int16)  # stored values, not HU: air at 24
    path = _write(raw, tmp_path / "raw.nrrd", spacing=(3.0, 3.0, 3.0))
    with pytest.raises(InputError) as e:
        load_ct(path)
    assert "do not look like CT in HU" in str(e.value) and "--rescale" in str(e.value) and path in str(e.value)
    v = load_ct(path, rescale=(1.0, -1024.0))
    np.testing.assert_array_equal(v.hu, ph.hu)
    assert v.metadata["rescale"] == "1,-1024"
    assert load_ct(path, force=True).hu.min() == 24.0
    with pytest.raises(InputError, match="invalid rescale"):
        load_ct(path, rescale=(0.0, 5.0))
    with pytest.raises(InputError, match="need two numbers"):
        load_ct(path, rescale=("a", 5.0))
    mr_like = np.random.default_rng(0).uniform(0, 800, (20, 30, 30)).astype(np.float32)
    with pytest.raises(InputError, match="do not look like CT"):
        load_ct(_write(mr_like, tmp_path / "mr.nii.gz"))
    nan = ph.hu.copy()
    nan[3, 3, 3] = np.nan
    with pytest.raises(InputError, match="NaN"):
        load_ct(_write(nan, tmp_path / "nan.mha"), force=True)


@pytest.mark.parametrize("suffix", [".nii", ".nii.gz", ".nrrd", ".mha"])
def test_truncated_and_garbage_files(small, tmp_path, suffix):
    good = save_volume(small, tmp_path / f"good{suffix}")
    data = good.read_bytes()
    bad = tmp_path / f"cut{suffix}"
    bad.write_bytes(data[: int(len(data) * 0.7)])
    with pytest.raises(InputError) as e:
        load_ct(bad)
    msg = str(e.value)
    assert str(bad) in msg and "truncated" in msg and "\n" not in msg
    junk = tmp_path / f"junk{suffix}"
    junk.write_bytes(b"this is not an image" * 10)
    with pytest.raises(InputError) as e:
        load_ct(junk)
    assert str(junk) in str(e.value) and "\n" not in str(e.value)


def test_bad_paths_and_shapes(tmp_path):
    with pytest.raises(InputError, match="no such file or folder"):
        load_ct(tmp_path / "nothere.nii.gz")
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(InputError, match="unsupported file type"):
        load_ct(tmp_path / "notes.txt")
    flat = np.full((40, 50), -1000, np.int16)
    flat[10:30, 10:40] = 40
    with pytest.raises(InputError, match=r"a 2-D image \(50 x 40 voxels\)"):
        load_ct(_write(flat, tmp_path / "slice.nrrd"))
    with pytest.raises(InputError, match="2-D image"):
        load_ct(_write(flat[None], tmp_path / "one.nii.gz"))
    rgb = np.zeros((10, 20, 30, 3), np.uint8)
    with pytest.raises(InputError, match="multi-component"):
        load_ct(_write(rgb, tmp_path / "rgb.mha"))
    four = sitk.JoinSeries([sitk.GetImageFromArray(np.zeros((5, 6, 7), np.int16))] * 3)
    sitk.WriteImage(four, str(tmp_path / "four.nii"))
    with pytest.raises(InputError, match="4-D image"):
        load_ct(tmp_path / "four.nii")
    folder = tmp_path / "folder"
    folder.mkdir()
    save_volume(Volume(hu=np.zeros((3, 4, 5)) - 1000, spacing=(1, 1, 1), origin=(0, 0, 0), direction=np.eye(3)),
                folder / "head.nii.gz")
    with pytest.raises(InputError, match=r"no DICOM image slices among its 1 file\(s\) \(it holds head.nii.gz"):
        load_ct(folder)
    with pytest.raises(InputError, match="DICOM folders only"):
        load_ct(_write(flat[None].repeat(3, 0), tmp_path / "ok.nrrd"), series="1.2.3")


def test_cli_phantom(tmp_path, capsys):
    out = tmp_path / "ph.nii.gz"
    assert main(["phantom", str(out), "--spacing", "2"]) == 0
    v = load_ct(out)
    np.testing.assert_array_equal(v.hu, make_phantom(spacing=2.0).volume.hu)
    bad = tmp_path / "ph.png"
    assert main(["phantom", str(bad), "--spacing", "3"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("craniosim: error: ") and str(bad) in err and "\n" not in err
    assert "Traceback" not in err and not bad.exists()
    assert main(["phantom", str(tmp_path / "fine.nii.gz"), "--spacing", "0.1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "spacing must be within 0.5..4 mm" in err and not (tmp_path / "fine.nii.gz").exists()


@pytest.mark.parametrize("dtype", [np.int16, np.uint8, np.float64])
def test_voxels_read_into_faulted_memory_are_the_stored_values(tmp_path, monkeypatch, dtype):
    """The float32 voxels written into memory faulted in while ITK reads (and, above the
    size limit, converted as before) are the stored values, writeable."""
    import importlib

    volume_module = importlib.import_module("craniosim.volume")
    rng = np.random.default_rng(1)
    arr = rng.integers(-1000, 2000, (12, 14, 16)) if dtype != np.uint8 else rng.integers(0, 255, (12, 14, 16))
    arr = arr.astype(dtype)
    arr[:, :3] = arr.min()  # some air for the HU check
    path = tmp_path / "ct.nrrd"
    _write(arr, path)
    for limit in (1 << 28, 0):
        monkeypatch.setattr(volume_module, "PREFAULT_MAX_VOXELS", limit)
        vol = load_ct(path, force=True)
        assert vol.hu.dtype == np.float32 and vol.hu.flags.writeable
        assert np.array_equal(vol.hu, arr.astype(np.float32))
