"""A corpus of bad and awkward inputs, written here into tmp_path, through the CLI.

Every case must give exit status 2, exactly one line on stderr (``craniosim: error:``,
captured at the file-descriptor level, so native VTK/ITK chatter would show), no
traceback, and leave nothing behind: no output folder, no hidden temporary, nothing new
beside the target. The classes: truncated and corrupt images of every format, NaN and
impossible spacing, odd DICOM series, broken plans, materials and model files, awkward
output paths and options, anatomy the program does not assume. A few cases also run in
a subprocess to prove the real exit status and stderr.
"""

from __future__ import annotations

import gzip
import json
import os
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pydicom
import pytest
import SimpleITK as sitk

from craniosim.cli import main
from craniosim.phantom import make_phantom
from craniosim.volume import Volume, save_volume

from dicom_series import write_series

CASES: dict[str, object] = {}


def case(name: str):
    def deco(fn):
        assert name not in CASES, name
        CASES[name] = fn
        return fn
    return deco


# --------------------------------------------------------------------------- inputs


@pytest.fixture(scope="module")
def small() -> Volume:
    """The phantom at 4 mm: a valid CT of every format in milliseconds."""
    return make_phantom(spacing=4.0).volume


@pytest.fixture(scope="module")
def face() -> Volume:
    ph = make_phantom(spacing=2.0)
    return Volume(hu=ph.volume.hu[17:65, 0:64, 11:75].copy(), spacing=(0.8, 0.9, 2.0), origin=(-40.0, -90.0, -110.0),
                  direction=np.eye(3))


@pytest.fixture(scope="module")
def phantom2():
    return make_phantom(spacing=2.0)


def _img(arr, spacing=(4.0, 4.0, 4.0)):
    img = sitk.GetImageFromArray(arr)
    img.SetSpacing([float(s) for s in spacing])
    return img


def _write(tmp, name, data: bytes) -> Path:
    p = tmp / name
    p.write_bytes(data)
    return p


class Ctx:
    def __init__(self, tmp: Path, small: Volume, face: Volume, phantom2, model_dir: Path):
        self.tmp, self.small, self.face, self.phantom2, self.model_dir = tmp, small, face, phantom2, model_dir
        self.out = tmp / "out"

    def good(self, suffix: str) -> Path:
        p = self.tmp / f"good{suffix}"
        if not p.exists():
            save_volume(self.small, p)
        return p

    def surfaces(self, path) -> list[str]:
        return ["surfaces", str(path), "--out", str(self.out)]

    def build(self, path, *extra) -> list[str]:
        return ["build", str(path), "--out", str(self.out), *extra]

    def plan(self, text: str, suffix: str = ".yaml") -> list[str]:
        p = self.tmp / f"plan{suffix}"
        p.write_text(text)
        return ["simulate", str(self.model_dir), "--plan", str(p), "--out", str(self.out), "--no-pictures"]

    def materials(self, text: str) -> list[str]:
        p = self.tmp / "materials.json"
        p.write_text(text)
        return ["simulate", str(self.model_dir), "--preset", "setback", "--materials", str(p), "--out", str(self.out),
                "--no-pictures"]

    def model(self, edit) -> list[str]:
        folder = self.tmp / "model"
        shutil.copytree(self.model_dir, folder)
        with np.load(folder / "model.npz", allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
        meta = json.loads(str(data["meta"]))
        edit(data, meta)
        data["meta"] = np.array(json.dumps(meta))
        with open(folder / "model.npz", "wb") as fh:
            np.savez(fh, **data)
        return ["simulate", str(folder), "--preset", "setback", "--out", str(self.out), "--no-pictures"]

    def dicom(self, edit, victim: int = 7, folder_name: str = "dcm") -> list[str]:
        folder = self.tmp / folder_name
        write_series(self.face, folder)
        edit(sorted(folder.iterdir())[victim], folder)
        return self.surfaces(folder)


# ---- truncated and corrupt images of every format

for _suffix in (".nii.gz", ".nii", ".nrrd", ".mha"):
    @case(f"image_truncated_half{_suffix}")
    def _(c, s=_suffix):
        data = c.good(s).read_bytes()
        return c.surfaces(_write(c.tmp, f"cut{s}", data[: len(data) // 2]))

    @case(f"image_empty_file{_suffix}")
    def _(c, s=_suffix):
        return c.surfaces(_write(c.tmp, f"empty{s}", b""))

    @case(f"image_random_bytes{_suffix}")
    def _(c, s=_suffix):
        return c.surfaces(_write(c.tmp, f"noise{s}", np.random.default_rng(1).bytes(5000)))


@case("nifti_gzip_bad_crc")
def _(c):
    b = bytearray(c.good(".nii.gz").read_bytes())
    b[-8] ^= 0xFF
    return c.surfaces(_write(c.tmp, "crc.nii.gz", bytes(b)))


for _suffix in (".nii.gz", ".nrrd", ".mha"):
    @case(f"compressed_stream_flipped_byte{_suffix}")
    def _(c, s=_suffix):
        b = bytearray(c.good(s).read_bytes())
        b[int(len(b) * 0.6)] ^= 0x55
        return c.surfaces(_write(c.tmp, f"flip{s}", bytes(b)))


@case("nrrd_gzip_bad_crc_trailer")
def _(c):
    b = bytearray(c.good(".nrrd").read_bytes())
    b[-6] ^= 0xFF
    return c.surfaces(_write(c.tmp, "crc.nrrd", bytes(b)))


@case("nhdr_missing_data_file")
def _(c):
    p = c.tmp / "head.nhdr"
    sitk.WriteImage(_img(c.small.hu.astype(np.int16)), str(p))
    for f in c.tmp.iterdir():
        if f.name.startswith("head.") and f.suffix != ".nhdr":
            f.unlink()
    return c.surfaces(p)


# ---- NaN, Inf and impossible geometry in every format

for _suffix in (".nii.gz", ".nii", ".nrrd", ".mha"):
    @case(f"nan_voxel{_suffix}")
    def _(c, s=_suffix):
        a = c.small.hu.copy()
        a[5, 5, 5] = np.nan
        sitk.WriteImage(_img(a), str(c.tmp / f"nan{s}"))
        return c.surfaces(c.tmp / f"nan{s}")


@case("inf_voxel_float64.nii.gz")
def _(c):
    a = c.small.hu.astype(np.float64)
    a[3, 3, 3] = np.inf
    sitk.WriteImage(_img(a), str(c.tmp / "inf.nii.gz"))
    return c.surfaces(c.tmp / "inf.nii.gz")


for _val in (0.0, -4.0, float("nan")):
    @case(f"nifti_pixdim_{_val}")
    def _(c, v=_val):
        h = bytearray(gzip.decompress(c.good(".nii.gz").read_bytes()))
        struct.pack_into("<f", h, 76 + 12, v)
        return c.surfaces(_write(c.tmp, "sp.nii", bytes(h)))

for _sp in ("4 4 0", "4 4 -4", "0 0 0"):
    @case(f"mha_element_spacing_{_sp.replace(' ', '_')}")
    def _(c, sp=_sp):
        b = c.good(".mha").read_bytes().replace(b"ElementSpacing = 4 4 4", f"ElementSpacing = {sp}".encode())
        return c.surfaces(_write(c.tmp, "sp.mha", b))

for _dirs in ("(4,0,0) (0,4,0) (0,0,0)", "(4,0,0) (0,4,0) (0,0,nan)", "(4,0,0) (4,0,0) (0,0,4)"):
    @case(f"nrrd_space_directions_{_dirs.replace(' ', '')}")
    def _(c, d=_dirs):
        b = c.good(".nrrd").read_bytes()
        i = b.find(b"space directions:")
        j = b.find(b"\n", i)
        return c.surfaces(_write(c.tmp, "sd.nrrd", b[:i] + f"space directions: {d}".encode() + b[j:]))


@case("spacing_absurdly_large_50mm.nrrd")
def _(c):
    sitk.WriteImage(_img(c.small.hu.astype(np.int16), (4.0, 4.0, 50.0)), str(c.tmp / "big.nrrd"))
    return c.surfaces(c.tmp / "big.nrrd")


@case("not_ct_values_all_zero.nrrd")
def _(c):
    sitk.WriteImage(_img(np.zeros((20, 20, 20), np.int16)), str(c.tmp / "zero.nrrd"))
    return c.surfaces(c.tmp / "zero.nrrd")


@case("two_d_image.nrrd")
def _(c):
    sitk.WriteImage(sitk.GetImageFromArray(c.small.hu[10].astype(np.int16)), str(c.tmp / "flat.nrrd"))
    return c.surfaces(c.tmp / "flat.nrrd")


@case("colour_image.mha")
def _(c):
    sitk.WriteImage(sitk.GetImageFromArray(np.zeros((8, 8, 8, 3), np.uint8), isVector=True), str(c.tmp / "rgb.mha"))
    return c.surfaces(c.tmp / "rgb.mha")


@case("unsupported_suffix.png")
def _(c):
    return c.surfaces(_write(c.tmp, "head.png", b"\x89PNG"))


@case("missing_input")
def _(c):
    return c.surfaces(c.tmp / "no_such.nrrd")


# ---- odd DICOM series


def _dcm_edit(fn):
    def edit(victim, folder):
        ds = pydicom.dcmread(victim)
        fn(ds)
        ds.save_as(victim)
    return edit


for _tag in ("ImagePositionPatient", "ImageOrientationPatient", "PixelSpacing", "PixelData", "SeriesInstanceUID", "Rows"):
    @case(f"dicom_slice_without_{_tag}")
    def _(c, tag=_tag):
        return c.dicom(_dcm_edit(lambda ds: delattr(ds, tag)))


@case("dicom_short_pixel_data")
def _(c):
    return c.dicom(_dcm_edit(lambda ds: setattr(ds, "PixelData", ds.PixelData[: len(ds.PixelData) // 2])))


@case("dicom_zero_pixel_spacing_one_slice")
def _(c):
    return c.dicom(_dcm_edit(lambda ds: setattr(ds, "PixelSpacing", [0, 0])))


@case("dicom_other_pixel_spacing_one_slice")
def _(c):
    return c.dicom(_dcm_edit(lambda ds: setattr(ds, "PixelSpacing", [0.5, 0.5])))


@case("dicom_nan_position")
def _(c):
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # pydicom warns that 'nan' is not a valid DS value: that is the point
        return c.dicom(_dcm_edit(lambda ds: setattr(ds, "ImagePositionPatient", [0, "nan", 0])))


@case("dicom_damaged_preamble")
def _(c):
    def edit(victim, folder):
        b = bytearray(victim.read_bytes())
        b[128:400] = bytes(272)
        victim.write_bytes(bytes(b))
    return c.dicom(edit)


@case("dicom_slice_overwritten_with_noise")
def _(c):
    return c.dicom(lambda v, f: v.write_bytes(np.random.default_rng(2).bytes(v.stat().st_size)))


@case("dicom_truncated_header")
def _(c):
    return c.dicom(lambda v, f: v.write_bytes(v.read_bytes()[:700]))


@case("dicom_truncated_pixels")
def _(c):
    return c.dicom(lambda v, f: v.write_bytes(v.read_bytes()[: int(v.stat().st_size * 0.6)]))


@case("dicom_missing_slice")
def _(c):
    return c.dicom(lambda v, f: v.unlink(), victim=10)


@case("dicom_duplicate_slice")
def _(c):
    return c.dicom(lambda v, f: shutil.copy(v, f / "copy_of_slice"))


@case("dicom_mr_series")
def _(c):
    write_series(c.face, c.tmp / "mr", modality="MR")
    return c.surfaces(c.tmp / "mr")


@case("dicom_uneven_spacing")
def _(c):
    n = c.face.hu.shape[0]
    z = np.arange(n) * 2.0
    z[20:] += 0.7
    pos = c.face.origin[None, :] + np.outer(z, [0, 0, 1.0])
    write_series(c.face, c.tmp / "uneven", positions=pos)
    return c.surfaces(c.tmp / "uneven")


@case("dicom_series_not_found")
def _(c):
    write_series(c.face, c.tmp / "dcm")
    return [*c.surfaces(c.tmp / "dcm"), "--series", "9.9.9"]


@case("dicom_empty_folder")
def _(c):
    (c.tmp / "empty").mkdir()
    return c.surfaces(c.tmp / "empty")


@case("dicom_folder_of_junk")
def _(c):
    (c.tmp / "junk").mkdir()
    (c.tmp / "junk" / "a.txt").write_text("hello")
    return c.surfaces(c.tmp / "junk")


@case("dicom_single_slice")
def _(c):
    write_series(Volume(c.face.hu[:1], c.face.spacing, c.face.origin, np.eye(3)), c.tmp / "one")
    return c.surfaces(c.tmp / "one")


# ---- broken plans

for _name, _text in {
    "plan_string_amount": "preset: setback\namount: six\n",
    "plan_numeric_string_in_translate": "moves: [{segment: mandible, translate: {posterior: '6'}}]\n",
    "plan_moves_mapping_not_list": "moves: {segment: mandible, translate: {posterior: 6}}\n",
    "plan_rotate_list_not_mapping": "moves: [{segment: mandible, rotate: [5, left]}]\n",
    "plan_cuts_mapping_not_list": "segments: [{name: chin, piece: mandible, cuts: {point: menton, normal: inferior}}]\n"
                                  "moves: [{segment: chin, translate: [0, -3, 0]}]\n",
    "plan_misspelt_key": "moves: [{segment: mandible, translat: {posterior: 6}}]\n",
    "plan_misspelt_top_key": "mooves: [{segment: mandible}]\n",
    "plan_misspelt_preset_param": "preset: lefort1\nparams: {heigth: 20}\n",
    "plan_unknown_preset": "preset: lefort9\n",
    "plan_unknown_direction": "moves: [{segment: mandible, translate: {backwards: 3}}]\n",
    "plan_nan_translation": "moves: [{segment: mandible, translate: [0, .nan, 0]}]\n",
    "plan_degrees_text": "moves: [{segment: mandible, rotate: {degrees: ten}}]\n",
    "plan_move_without_segment": "moves: [{translate: [0, 3, 0]}]\n",
    "plan_unknown_segment": "moves: [{segment: maxila, translate: [0, 3, 0]}]\n",
    "plan_unknown_piece": "segments: [{name: chin, piece: jaw, cuts: [{point: menton, normal: inferior}]}]\n",
    "plan_is_a_list": "- setback\n- 6\n",
    "plan_yaml_syntax_error": "moves: [{segment: mandible,\n",
    "plan_empty_file": "",
    "plan_too_large_move": "moves: [{segment: mandible, translate: {posterior: 35}}]\n",
}.items():
    @case(_name)
    def _(c, t=_text):
        return c.plan(t)


@case("plan_json_syntax_error")
def _(c):
    return c.plan('{"moves": [', ".json")


@case("plan_file_missing")
def _(c):
    return ["simulate", str(c.model_dir), "--plan", str(c.tmp / "nope.yaml"), "--out", str(c.out)]


# ---- broken materials

for _name, _text in {
    "materials_unknown_parameter": '{"layers": {"deep": {"alfa": 0.5}}}',
    "materials_string_value": '{"layers": {"deep": {"alpha": "high"}}}',
    "materials_alpha_above_1": '{"layers": {"deep": {"alpha": 1.5}}}',
    "materials_negative_beta": '{"layers": {"deep": {"beta": -1}}}',
    "materials_layers_is_a_list": '{"layers": [{"alpha": 0.5}]}',
    "materials_missing_layers": '{"deep": {"alpha": 0.5}}',
    "materials_unknown_layer": '{"layers": {"bone": {"alpha": 0.5}}}',
    "materials_not_json": "{alpha: 0.5",
}.items():
    @case(_name)
    def _(c, t=_text):
        return c.materials(t)


# ---- broken model folders


@case("model_missing_array")
def _(c):
    return c.model(lambda d, m: d.pop("springs"))


@case("model_missing_meta_key")
def _(c):
    return c.model(lambda d, m: m.pop("landmarks"))


@case("model_nodes_wrong_shape")
def _(c):
    return c.model(lambda d, m: d.__setitem__("nodes", d["nodes"][:, :2].copy()))


@case("model_nan_nodes")
def _(c):
    def edit(d, m):
        d["nodes"] = d["nodes"].copy()
        d["nodes"][0, 0] = np.nan
    return c.model(edit)


@case("model_spring_index_out_of_range")
def _(c):
    def edit(d, m):
        d["springs"] = d["springs"].copy()
        d["springs"][0, 0] = 10 ** 7
    return c.model(edit)


@case("model_layer_material_text")
def _(c):
    return c.model(lambda d, m: m["layers"][0]["material"].__setitem__("alpha", "soft"))


@case("model_npz_garbage")
def _(c):
    (c.tmp / "junk_model").mkdir()
    (c.tmp / "junk_model" / "model.npz").write_bytes(b"not a zip")
    return ["simulate", str(c.tmp / "junk_model"), "--preset", "setback", "--out", str(c.out)]


@case("model_folder_without_npz")
def _(c):
    (c.tmp / "empty_model").mkdir()
    return ["simulate", str(c.tmp / "empty_model"), "--preset", "setback", "--out", str(c.out)]


# ---- awkward output paths and options


@case("out_empty_string")
def _(c):
    return ["simulate", str(c.model_dir), "--preset", "setback", "--out", ""]


@case("out_is_an_existing_file")
def _(c):
    (c.tmp / "file.txt").write_text("mine")
    return ["simulate", str(c.model_dir), "--preset", "setback", "--out", str(c.tmp / "file.txt")]


@case("out_is_the_model")
def _(c):
    return ["simulate", str(c.model_dir), "--preset", "setback", "--out", str(c.model_dir)]


@case("out_inside_the_model")
def _(c):
    return ["simulate", str(c.model_dir), "--preset", "setback", "--out", str(c.model_dir / "results")]


@case("out_is_the_ct_input")
def _(c):
    return ["build", str(c.good(".nrrd")), "--out", str(c.good(".nrrd"))]


@case("out_contains_the_plan")
def _(c):
    (c.tmp / "work").mkdir()
    (c.tmp / "work" / "plan.yaml").write_text("preset: setback\n")
    return ["simulate", str(c.model_dir), "--plan", str(c.tmp / "work" / "plan.yaml"), "--out", str(c.tmp / "work"),
            "--overwrite"]


@case("out_not_empty_without_overwrite")
def _(c):
    c.out.mkdir()
    (c.out / "notes.txt").write_text("mine")
    return ["simulate", str(c.model_dir), "--preset", "setback", "--out", str(c.out)]


@case("out_below_a_file")
def _(c):
    (c.tmp / "file.txt").write_text("mine")
    return ["simulate", str(c.model_dir), "--preset", "setback", "--out", str(c.tmp / "file.txt" / "sub")]


@case("out_not_writable")
def _(c):
    if os.geteuid() == 0:  # root writes everywhere but here
        return ["simulate", str(c.model_dir), "--preset", "setback", "--out", "/sys/craniosim_out"]
    ro = c.tmp / "ro"
    ro.mkdir(mode=0o500)
    return ["simulate", str(c.model_dir), "--preset", "setback", "--out", str(ro / "out")]


@case("phantom_output_exists")
def _(c):
    (c.tmp / "head.nii.gz").write_bytes(b"mine")
    return ["phantom", str(c.tmp / "head.nii.gz"), "--spacing", "4"]


@case("phantom_output_is_a_folder")
def _(c):
    (c.tmp / "head.nii.gz").mkdir()
    return ["phantom", str(c.tmp / "head.nii.gz"), "--spacing", "4"]


@case("phantom_bad_spacing")
def _(c):
    return ["phantom", str(c.tmp / "head.nii.gz"), "--spacing", "0.1"]


@case("negative_decimation_target")
def _(c):
    return c.build("phantom", "--skin-faces", "-5")


@case("lip_level_outside_the_face")
def _(c):
    return c.build(c.good(".nrrd"), "--lip-z", "400")


@case("frames_zero")
def _(c):
    return ["simulate", str(c.model_dir), "--preset", "mouth_opening", "--frames", "0", "--out", str(c.out)]


@case("amount_not_a_number_option")
def _(c):
    return ["simulate", str(c.model_dir), "--preset", "setback", "--amount", "six", "--out", str(c.out)]


@case("rescale_zero_slope")
def _(c):
    return [*c.surfaces(c.good(".nrrd")), "--rescale", "0,0"]


@case("bone_threshold_above_all_bone")
def _(c):
    return c.build(c.good(".nrrd"), "--bone-hu", "5000")


# ---- anatomy the program does not assume


@case("anatomy_no_mandible")
def _(c):
    ph = c.phantom2
    hu = ph.volume.hu.copy()
    hu[ph.mandible_mask] = 40.0  # the mandible body replaced by soft tissue
    save_volume(Volume(hu, ph.volume.spacing, ph.volume.origin, ph.volume.direction), c.tmp / "nomand.nrrd")
    return c.build(c.tmp / "nomand.nrrd")


@case("anatomy_face_cut_by_field_of_view")
def _(c):
    v = c.phantom2.volume
    j0 = 18  # 36 mm off the front: nose and lips cut
    save_volume(Volume(v.hu[:, j0:, :].copy(), v.spacing, v.origin + [0.0, j0 * v.spacing[1], 0.0], v.direction),
                c.tmp / "cut.nrrd")
    return c.build(c.tmp / "cut.nrrd")


@case("anatomy_chin_cut_by_field_of_view")
def _(c):
    ph = c.phantom2
    v = ph.volume
    k0 = int(np.flatnonzero(ph.mandible_mask.any(axis=(1, 2)))[0]) + 6
    save_volume(Volume(v.hu[k0:].copy(), v.spacing, v.origin + [0.0, 0.0, k0 * v.spacing[2]], v.direction),
                c.tmp / "chin.nrrd")
    return c.surfaces(c.tmp / "chin.nrrd")


# --------------------------------------------------------------------------- the runner


def _listing(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


def test_the_corpus_is_large():
    assert len(CASES) >= 60, len(CASES)


@pytest.mark.parametrize("name", sorted(CASES))
def test_bad_input_gives_one_line_exit_2_and_no_output(name, tmp_path, capfd, small, face, phantom2, model_dir):
    ctx = Ctx(tmp_path, small, face, phantom2, model_dir)
    argv = CASES[name](ctx)
    model_before = _listing(model_dir)
    before = _listing(tmp_path)
    capfd.readouterr()
    try:
        rc = main(argv)
    except SystemExit as exc:  # usage errors from argparse
        rc = exc.code
    out, err = capfd.readouterr()
    lines = err.strip().splitlines()
    assert rc == 2, (name, rc, err)
    assert len(lines) == 1 and lines[0].startswith("craniosim: error: "), (name, err)
    assert "Traceback" not in err and "np.float64" not in err
    assert _listing(tmp_path) == before, (name, _listing(tmp_path) ^ before)  # nothing written, nothing hidden
    assert _listing(model_dir) == model_before


@pytest.mark.parametrize("name, fragment", [
    ("nifti_gzip_bad_crc", "checksum"),
    ("nan_voxel.nii.gz", "NaN"),
    ("dicom_slice_without_ImagePositionPatient", "IM00007: DICOM image slice without ImagePositionPatient"),
    ("dicom_short_pixel_data", "short pixel data"),
    ("dicom_zero_pixel_spacing_one_slice", "PixelSpacing"),
    ("dicom_damaged_preamble", "IM00007: not a readable DICOM file"),
    ("plan_misspelt_preset_param", "did you mean 'height'?"),
    ("plan_misspelt_key", "moves[1]: unknown key 'translat' (did you mean 'translate'?)"),
    ("plan_unknown_segment", "plan.yaml: move of unknown segment 'maxila'"),
    ("plan_too_large_move", "plan.yaml: move of 'mandible': translation 35.0 mm exceeds the sanity bound"),
    ("plan_string_amount", "amount: expected a number"),
    ("plan_moves_mapping_not_list", "moves: expected a list of moves, got a mapping"),
    ("materials_unknown_parameter", "did you mean 'alpha'?"),
    ("model_missing_array", "the array 'springs' is missing"),
    ("negative_decimation_target", "--skin-faces"),
    ("out_is_the_model", "is the input"),
    ("anatomy_no_mandible", "anatomy check"),
    ("anatomy_face_cut_by_field_of_view", "field of view"),
    ("spacing_absurdly_large_50mm.nrrd", "implausible voxel spacing"),
])
def test_messages_name_the_file_key_and_problem(name, fragment, tmp_path, capfd, small, face, phantom2, model_dir):
    argv = CASES[name](Ctx(tmp_path, small, face, phantom2, model_dir))
    capfd.readouterr()
    assert main(argv) == 2
    err = capfd.readouterr().err
    assert fragment in err, err


@pytest.mark.parametrize("name", ["nifti_gzip_bad_crc", "plan_misspelt_key", "out_empty_string"])
def test_real_exit_status_and_stderr_in_a_subprocess(name, tmp_path, small, face, phantom2, model_dir):
    argv = CASES[name](Ctx(tmp_path, small, face, phantom2, model_dir))
    before = _listing(tmp_path)
    r = subprocess.run([sys.executable, "-m", "craniosim", *argv], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("craniosim: error: "), r.stderr
    assert _listing(tmp_path) == before
