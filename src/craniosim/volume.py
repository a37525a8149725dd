"""CT volumes: the :class:`Volume` data type, :func:`load_ct` and :func:`save_volume`.

Conventions
-----------
* ``Volume.hu`` is a float32 array indexed ``hu[k, j, i]`` (slice, row, column), the
  order SimpleITK's ``GetArrayFromImage`` uses.
* Geometry follows ITK/DICOM: the physical (patient, LPS, millimetre) position of
  voxel index ``(i, j, k)`` is ``origin + direction @ (spacing * (i, j, k))`` where
  the columns of ``direction`` are the unit vectors of the i, j and k axes in LPS.
* LPS: +x towards the patient's Left, +y Posterior, +z Superior.

Loading (:func:`load_ct`)
-------------------------
* **DICOM folder** (searched recursively; any file names and order; files that are
  not DICOM are skipped). Slices are grouped by SeriesInstanceUID; the CT series with
  the most slices is read unless ``series=`` names a SeriesInstanceUID (or its
  SeriesNumber). Slices are sorted along the slice normal (row x column direction
  cosines) by ImagePositionPatient; the direction cosines are kept, so the k axis of
  the returned volume points along the normal. Each slice's RescaleSlope/Intercept is
  applied (by SimpleITK/GDCM, which also decodes compressed transfer syntaxes).
  **Missing slices or uneven slice spacing are refused** with a message naming the
  gap (a silently interpolated slab would put invented anatomy in the model); with
  ``force=True`` the slices are resampled linearly onto the median spacing and
  ``metadata["resampled"]`` says so. Gantry-tilted (sheared) series and mixed
  orientations are refused.
* **NIfTI** (.nii, .nii.gz), **NRRD** (.nrrd, .nhdr) and **MetaImage** (.mha, .mhd) via
  SimpleITK, which reports every format in LPS (it converts NIfTI's RAS).
* ``rescale=(slope, intercept)`` maps the values as read to HU (``slope*v+intercept``),
  for images that are not stored in HU.
* A sanity check refuses images that do not look like CT in HU (at least 0.5 % of the
  voxels below -500 HU, i.e. air, and some tissue above -200 HU), and DICOM series whose
  Modality is not CT, unless ``force=True``.
* ``metadata`` holds non-identifying fields only, copied from a fixed list: modality,
  manufacturer, manufacturer_model, slice_thickness_mm, kvp, convolution_kernel,
  body_part, series_description, number_of_slices, rows, columns, source_format (and
  resampled). Patient name/ID/birth date, institution, physicians, accession numbers,
  dates and UIDs are never copied.

Every problem with the input raises :class:`~craniosim.errors.InputError` with a
one-line message that names the file and the problem.
"""

from __future__ import annotations

import contextlib
import errno
import functools
import gzip
import math
import os
import struct
import tempfile
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import InputError
from .heap import kept_heap
from .output import output_file


@dataclass(eq=False)
class Volume:
    """A CT volume in Hounsfield units with its patient-frame geometry."""

    hu: np.ndarray
    spacing: np.ndarray
    origin: np.ndarray
    direction: np.ndarray
    metadata: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.hu = np.asarray(self.hu, dtype=np.float32)
        self.spacing = np.asarray(self.spacing, dtype=np.float64).reshape(3)
        self.origin = np.asarray(self.origin, dtype=np.float64).reshape(3)
        self.direction = np.asarray(self.direction, dtype=np.float64).reshape(3, 3)

    @property
    def shape_ijk(self) -> tuple[int, int, int]:
        """Number of voxels along i, j, k."""
        k, j, i = self.hu.shape
        return (i, j, k)

    @property
    def affine(self) -> np.ndarray:
        """4 x 4 matrix mapping homogeneous voxel index (i, j, k, 1) to LPS mm."""
        a = np.eye(4)
        a[:3, :3] = self.direction * self.spacing[None, :]
        a[:3, 3] = self.origin
        return a

    def index_to_lps(self, ijk: np.ndarray) -> np.ndarray:
        """Map continuous voxel indices to patient coordinates.

        Parameters
        ----------
        ijk : numpy.ndarray
            (n, 3) voxel indices (i, j, k), continuous.

        Returns
        -------
        numpy.ndarray
            (n, 3) LPS positions (mm): ``origin + direction @ (spacing * ijk)``.

        Examples
        --------
        >>> v = Volume(np.zeros((2, 2, 2)), [0.5, 0.5, 2.0], [10.0, 0.0, 0.0], np.eye(3))
        >>> v.index_to_lps(np.array([[1.0, 1.0, 1.0]])).tolist()
        [[10.5, 0.5, 2.0]]
        """
        ijk = np.asarray(ijk, dtype=np.float64)
        return ijk @ (self.direction * self.spacing[None, :]).T + self.origin

    def lps_to_index(self, xyz: np.ndarray) -> np.ndarray:
        """Map patient coordinates to continuous voxel indices (the inverse of :meth:`index_to_lps`).

        Parameters
        ----------
        xyz : numpy.ndarray
            (n, 3) LPS positions (mm).

        Returns
        -------
        numpy.ndarray
            (n, 3) voxel indices (i, j, k), continuous.
        """
        xyz = np.asarray(xyz, dtype=np.float64)
        m = self.direction * self.spacing[None, :]
        return np.linalg.solve(m, (xyz - self.origin).T).T


# ---------------------------------------------------------------------------------------
# loading

#: File suffixes read by SimpleITK, with the name of the format.
IMAGE_SUFFIXES = {
    ".nii": "nifti",
    ".nii.gz": "nifti",
    ".nrrd": "nrrd",
    ".nhdr": "nrrd",
    ".mha": "metaimage",
    ".mhd": "metaimage",
}
#: Suffixes :func:`save_volume` writes.
SAVE_SUFFIXES = (".nii", ".nii.gz", ".nrrd", ".mha")

#: Non-identifying DICOM attributes copied into ``Volume.metadata`` (keyword -> key).
DICOM_METADATA = {
    "Modality": "modality",
    "Manufacturer": "manufacturer",
    "ManufacturerModelName": "manufacturer_model",
    "SliceThickness": "slice_thickness_mm",
    "KVP": "kvp",
    "ConvolutionKernel": "convolution_kernel",
    "BodyPartExamined": "body_part",
    "SeriesDescription": "series_description",
}
_DICOM_TAGS = [
    "SeriesInstanceUID",
    "SeriesNumber",
    "ImagePositionPatient",
    "ImageOrientationPatient",
    "PixelSpacing",
    "Rows",
    "Columns",
    "SamplesPerPixel",
    "NumberOfFrames",
    "BitsAllocated",
    "PixelData",
    *DICOM_METADATA,
]
#: The tags every slice of a series needs to be placed in the volume.
_GEOMETRY_TAGS = ("ImagePositionPatient", "ImageOrientationPatient", "PixelSpacing")


def _suffix(path: Path) -> str:
    name = path.name.lower()
    return ".nii.gz" if name.endswith(".nii.gz") else path.suffix.lower()


def load_ct(
    path: str | os.PathLike,
    *,
    series: str | None = None,
    rescale: tuple[float, float] | None = None,
    force: bool = False,
) -> Volume:
    """Read a head CT: a DICOM folder, NIfTI, NRRD/NHDR or MHA/MHD file.

    Parameters
    ----------
    path : str or os.PathLike
        DICOM folder (or one DICOM file of the series) or image file.
    series : str, optional
        SeriesInstanceUID (or SeriesNumber) to read from a DICOM folder; default the CT
        series with the most slices.
    rescale : tuple of float, optional
        ``(slope, intercept)`` mapping the values as read to HU.
    force : bool
        Accept a non-CT modality, an image that fails the HU sanity check, and uneven
        DICOM slice spacing (resampled to the median spacing).

    Returns
    -------
    Volume
        float32 HU indexed ``[k, j, i]``, spacing (mm), origin (mm), direction (LPS) and
        non-identifying metadata.

    Raises
    ------
    InputError
        For a missing, unreadable or unsuitable input (one line naming the file).

    Examples
    --------
    >>> import tempfile, pathlib
    >>> from craniosim import make_phantom
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "head.nrrd"
    >>> _ = save_volume(make_phantom(spacing=4.0).volume, path)
    >>> vol = load_ct(path)
    >>> vol.spacing.tolist(), vol.hu.dtype.name
    ([4.0, 4.0, 4.0], 'float32')
    """
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such file or folder")
    with kept_heap():  # the reader's big blocks reuse freed pages (craniosim.heap)
        vol, finite = _read(p, series, force)
    _check_geometry(vol, p)
    if rescale is not None:
        try:
            slope, intercept = (float(v) for v in rescale)
        except (TypeError, ValueError):
            raise InputError(f"{p}: invalid rescale {rescale!r} (need two numbers SLOPE,INTERCEPT)") from None
        if not (np.isfinite(slope) and np.isfinite(intercept)) or slope == 0:
            raise InputError(f"{p}: invalid rescale {rescale!r} (need a finite non-zero slope)")
        vol.hu *= np.float32(slope)
        vol.hu += np.float32(intercept)
        vol.metadata["rescale"] = f"{slope:g},{intercept:g}"
        finite = False  # a huge slope can overflow float32
    _check_hu(vol, p, force, finite)
    return vol


def _read(p: Path, series: str | None, force: bool) -> tuple[Volume, bool]:
    """The CT at ``p`` as :func:`load_ct` reads it (before its checks and rescale), and
    whether its voxels are finite by their stored type (integers)."""
    if p.is_dir():
        return _load_dicom_dir(p, series=series, force=force), False
    if _suffix(p) in IMAGE_SUFFIXES:
        if series is not None:
            raise InputError(f"{p}: --series applies to DICOM folders only")
        return _load_image_file(p)
    if _is_dicom_file(p):
        return _load_dicom_dir(p.parent, series=series, force=force, member=p), False
    raise InputError(
        f"{p}: unsupported file type (expected a DICOM folder, .nii, .nii.gz, .nrrd, .nhdr, .mha or .mhd)"
    )


def _check_hu(vol: Volume, p: Path, force: bool, finite: bool = False) -> None:
    """Refuse (unless ``force``) an image that does not look like CT in HU; ``finite``: the
    voxels are known to be finite (integers as stored), so they need no pass to check it."""
    hu = vol.hu
    if not finite and not (np.isfinite(hu.min()) and np.isfinite(hu.max())):  # NaN propagates through min/max
        raise InputError(f"{p}: image contains NaN or infinite values")
    if force:
        return
    sample = hu[:: max(1, hu.shape[0] // 24)]  # whole slices: contiguous memory
    air = np.count_nonzero(sample < -500) / sample.size
    tissue = np.count_nonzero(sample > -200) / sample.size
    if air < 0.005 or tissue < 0.001:
        lo, hi = float(sample.min()), float(sample.max())
        raise InputError(
            f"{p}: values {lo:.0f}..{hi:.0f} do not look like CT in HU (air below -500 HU in "
            f"{100 * air:.1f}% of voxels); give --rescale SLOPE,INTERCEPT, or --force to load it anyway"
        )


def _check_3d(shape_ijk: Sequence[int], p: Path) -> None:
    if len(shape_ijk) < 3 or min(shape_ijk[:3]) < 2:
        dims = " x ".join(str(int(n)) for n in shape_ijk)
        raise InputError(f"{p}: a 2-D image ({dims} voxels); a 3-D CT volume is needed")


def _load_image_file(p: Path) -> tuple[Volume, bool]:
    """The image file as a Volume, and whether its voxels are finite by their stored type."""
    import SimpleITK as sitk

    fmt = IMAGE_SUFFIXES[_suffix(p)]
    native: list[str] = []
    try:
        with _native_output(native):
            reader = sitk.ImageFileReader()
            reader.SetFileName(str(p))
            reader.ReadImageInformation()
            size = reader.GetSize()
            if reader.GetNumberOfComponents() != 1:
                raise InputError(f"{p}: a multi-component (colour or vector) image; a scalar CT volume is needed")
            if len(size) == 4 and size[3] == 1:
                reader.SetExtractIndex([0, 0, 0, 0])
                reader.SetExtractSize([size[0], size[1], size[2], 0])
            elif len(size) > 3:
                dims = " x ".join(map(str, size))
                raise InputError(f"{p}: a {len(size)}-D image ({dims}); a 3-D CT volume is needed")
            _check_3d(size, p)
            # verify the data (complete, checksums, NaN in NIfTI) while ITK decodes them
            # (zlib releases the GIL); ITK's result is used only once the check passed
            from concurrent.futures import ThreadPoolExecutor

            check = {"nifti": _check_nifti_complete, "nrrd": _check_nrrd_stream}.get(fmt, _check_meta_stream)
            shape = tuple(int(n) for n in size[:3][::-1])
            with ThreadPoolExecutor(max_workers=2) as pool:
                verified = pool.submit(check, p)
                # and the memory of the float32 voxels is faulted in meanwhile (the kernel's
                # page work, a good part of a first big array's cost, in parallel too)
                memory = pool.submit(_touched, shape) if math.prod(shape) <= PREFAULT_MAX_VOXELS else None
                try:
                    img = reader.Execute()
                except RuntimeError:
                    verified.result()  # a damaged stream explains the failure best
                    raise
                verified.result()
                out = memory.result() if memory is not None else None
    except RuntimeError as exc:
        why = _first_line(exc)
        if native and ("no such file" in why.lower() or "reason:" in why.lower()):
            why = " ".join(native[:2])
        text = str(exc)
        if "spacing" in why.lower():
            raise InputError(f"{p}: impossible voxel spacing in the {fmt} header ({why})") from None
        if "Bad direction" in text:
            raise InputError(f"{p}: invalid direction cosines in the {fmt} header (two axes are parallel)") from None
        if fmt in ("nrrd", "metaimage"):  # a missing data file or a damaged stream says more
            (_check_nrrd_stream if fmt == "nrrd" else _check_meta_stream)(p)
        if "Unable to determine ImageIO" in text:
            raise InputError(f"{p}: not a readable {fmt} file (empty, or not {fmt} content)") from None
        parse = [ln.split(":", 1)[-1].strip() for ln in text.splitlines() if "trouble parsing" in ln]
        if parse:
            raise InputError(f"{p}: invalid {fmt} header ({parse[0]})") from None
        raise InputError(f"{p}: cannot read {fmt} image, unreadable or truncated ({why})") from None
    raw = sitk.GetArrayViewFromImage(img)
    if raw.dtype.kind == "f" and not np.isfinite(raw).all():  # before any cast
        raise InputError(f"{p}: image contains NaN or infinite values ({int(np.count_nonzero(~np.isfinite(raw)))} voxels)")
    if out is not None and out.shape == raw.shape:
        np.copyto(out, raw, casting="unsafe")  # one pass: stored type -> float32 (as astype)
        hu = out
    else:
        hu = raw.astype(np.float32)
    integers = raw.dtype.kind in "biu"  # every integer type fits float32's range
    if not integers and not np.isfinite(hu).all():
        raise InputError(f"{p}: values too large for a CT image (beyond float32 range)")
    return Volume(
        hu=hu,
        spacing=img.GetSpacing(),
        origin=img.GetOrigin(),
        direction=np.array(img.GetDirection()).reshape(3, 3),
        metadata={"source_format": fmt, "number_of_slices": str(hu.shape[0])},
    ), integers


#: Images of at most this many voxels get their float32 memory faulted in while ITK reads.
PREFAULT_MAX_VOXELS = 1 << 28


def _touched(shape: tuple[int, ...]) -> np.ndarray:
    """A float32 array of ``shape`` whose memory is written once (its pages are in)."""
    out = np.empty(shape, dtype=np.float32)
    out.fill(0.0)
    return out


@contextlib.contextmanager
def _native_output(lines: list[str]):
    """Capture what C++ libraries print on stdout/stderr (file descriptors 1 and 2)."""
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        saved = []
        try:
            for fd in (1, 2):
                try:
                    saved.append((fd, os.dup(fd)))
                    os.dup2(tmp.fileno(), fd)
                except OSError:
                    pass
            yield lines
        finally:
            for fd, dup in saved:
                os.dup2(dup, fd)
                os.close(dup)
            tmp.seek(0)
            text = tmp.read().decode("utf-8", "replace")
            lines.extend(" ".join(ln.split()) for ln in text.splitlines() if ln.strip())


#: Largest voxel size accepted (mm); a head CT has voxels of 0.2-5 mm.
MAX_SPACING_MM = 20.0

_NIFTI_FLOATS = {16: "<f4", 64: "<f8"}


def _check_geometry(vol: "Volume", p: Path) -> None:
    """Refuse impossible geometry: non-finite, zero, negative or absurd spacing (> 20 mm),
    a non-finite origin, a singular or non-finite direction matrix."""
    sp = vol.spacing
    if not np.all(np.isfinite(sp)) or np.any(sp <= 0):
        raise InputError(f"{p}: impossible voxel spacing {_fmt3(sp)} mm (must be finite and positive)")
    if np.any(sp > MAX_SPACING_MM):
        raise InputError(f"{p}: implausible voxel spacing {_fmt3(sp)} mm (a head CT has voxels under "
                         f"{MAX_SPACING_MM:g} mm; check the header)")
    if not np.all(np.isfinite(vol.origin)):
        raise InputError(f"{p}: the image origin is not finite ({_fmt3(vol.origin)})")
    d = vol.direction
    if not np.all(np.isfinite(d)) or abs(float(np.linalg.det(d))) < 1e-3:
        raise InputError(f"{p}: invalid direction cosines (not finite, or the axes are parallel)")


def _fmt3(v) -> str:
    return "(" + ", ".join(f"{float(x):g}" for x in np.asarray(v).reshape(-1)) + ")"


class _NonFinite:
    """A sink for a stream of little-endian float voxels that counts NaN and infinities."""

    def __init__(self, dtype: str, start: int, nbytes: int) -> None:
        self.dtype, self.start, self.end = np.dtype(dtype), start, start + nbytes
        self.pos, self.rest, self.bad = 0, b"", 0

    def __call__(self, data: bytes) -> None:
        lo, hi = self.pos, self.pos + len(data)
        self.pos = hi
        a, b = max(lo, self.start), min(hi, self.end)
        if a >= b:
            return
        buf = self.rest + data[a - lo : b - lo]
        n = len(buf) // self.dtype.itemsize * self.dtype.itemsize
        self.rest = buf[n:]
        if n:
            self.bad += int(np.count_nonzero(~np.isfinite(np.frombuffer(buf[:n], dtype=self.dtype))))


@functools.lru_cache(maxsize=1)
def _inflater():
    """The inflate module of :func:`_inflate` and the errors a damaged stream raises there:
    ISA-L's (``isal.isal_zlib``: the same streams and checks as zlib's, about three times
    faster: 0.08 against 0.25 s for vhf_head_ct.nrrd), else zlib."""
    try:
        from isal import isal_zlib
    except ImportError:  # pragma: no cover - isal is a dependency; zlib does the same, slower
        return zlib, (zlib.error,)
    return isal_zlib, (zlib.error, isal_zlib.error)


def _inflate(path: Path, offset: int, wbits: int, p: Path, what: str, sink=None) -> int:
    """Decompress a zlib/gzip stream from ``offset`` to its end, verifying its checksum
    (gzip CRC-32 or zlib Adler-32); the decompressed length. ``sink`` sees the bytes."""
    inflater, errors = _inflater()
    d = inflater.decompressobj(wbits)
    n = 0
    try:
        with open(path, "rb") as fh:
            fh.seek(offset)
            while chunk := fh.read(1 << 18):  # small pieces: the output stays in cache (2x faster)
                while chunk:
                    out = d.decompress(chunk)
                    n += len(out)
                    if sink is not None:
                        sink(out)
                    chunk = b""
                    if d.eof:
                        rest = d.unused_data
                        if wbits > 16 + 8 and rest.startswith(b"\x1f\x8b"):  # another gzip member
                            d = inflater.decompressobj(wbits)
                            chunk = rest
                        elif rest.strip(b"\x00"):
                            raise InputError(f"{p}: corrupt {what}: data after the end of the compressed stream")
                if d.eof and not d.unused_data.startswith(b"\x1f\x8b"):
                    break
    except errors as exc:
        why = "checksum mismatch" if "check" in str(exc).lower() else _inflate_why(exc)
        raise InputError(f"{p}: corrupt {what} ({why}): the file is damaged") from None
    except OSError as exc:
        raise InputError(f"{p}: cannot read {what} ({exc.strerror or exc})") from None
    if not d.eof:
        raise InputError(f"{p}: truncated {what} (the compressed stream ends early)")
    return n


def _inflate_why(exc: BaseException) -> str:
    """The reason in an inflate error's message, without its code ("Error -3 while
    decompressing data: invalid block type" (zlib), "Error -3 Invalid ..." (ISA-L))."""
    text = str(exc)
    if ":" in text:
        return text.split(":")[-1].strip()
    words = text.split()
    if len(words) > 2 and words[0] == "Error" and words[1].lstrip("-").isdigit():
        words = words[2:]
    return " ".join(words).strip() or type(exc).__name__


def _check_nifti_complete(p: Path) -> None:
    """Refuse a NIfTI file whose voxel data is shorter than its header says, whose gzip
    stream is damaged (CRC), or whose float voxels hold NaN or infinities.

    (SimpleITK's NIfTI reader silently zero-fills truncated files and turns NaN into 0.)
    """
    gz = _suffix(p) == ".nii.gz"
    try:
        with gzip.open(p, "rb") if gz else open(p, "rb") as fh:
            hdr = fh.read(352)
    except (OSError, EOFError, zlib.error) as exc:
        raise InputError(f"{p}: unreadable or truncated NIfTI file ({exc})") from None
    expected = sink = None
    for end in "<>":
        if len(hdr) >= 348 and struct.unpack(end + "i", hdr[:4])[0] == 348:
            dim = struct.unpack(end + "8h", hdr[40:56])
            datatype = struct.unpack(end + "h", hdr[70:72])[0]
            bitpix = struct.unpack(end + "h", hdr[72:74])[0]
            vox_offset = int(struct.unpack(end + "f", hdr[108:112])[0])
            nd = max(1, min(int(dim[0]), 7))
            pixdim = struct.unpack(end + "8f", hdr[76:108])[1 : min(nd, 3) + 1]
            if not all(math.isfinite(v) and v > 0 for v in pixdim):
                raise InputError(f"{p}: impossible voxel spacing {_fmt3(pixdim)} mm in the NIfTI header (pixdim "
                                 "must be finite and positive)")
            start = max(vox_offset, 352)
            nbytes = int(np.prod([max(1, d) for d in dim[1 : nd + 1]])) * bitpix // 8
            expected = start + nbytes
            if datatype in _NIFTI_FLOATS:
                sink = _NonFinite(end + _NIFTI_FLOATS[datatype][1:], start, nbytes)
        elif len(hdr) >= 540 - 192 and struct.unpack(end + "i", hdr[:4])[0] == 540:
            return  # NIfTI-2: leave it to the reader
    if expected is None:
        raise InputError(f"{p}: not a NIfTI-1 file (bad header)")
    if gz:
        size = _inflate(p, 0, 16 + zlib.MAX_WBITS, p, "gzip stream", sink)
    else:
        size = p.stat().st_size
        if sink is not None and size >= expected:
            with open(p, "rb") as fh:
                while chunk := fh.read(1 << 22):
                    sink(chunk)
    if size < expected:
        raise InputError(f"{p}: truncated NIfTI file ({size} of {expected} bytes)")
    if sink is not None and sink.bad:
        raise InputError(f"{p}: image contains NaN or infinite values ({sink.bad} voxels)")


def _text_header(p: Path, limit: int = 1 << 16) -> tuple[bytes, int]:
    with open(p, "rb") as fh:
        return fh.read(limit), 0


def _check_nrrd_stream(p: Path) -> None:
    """Verify the compressed voxel data of a NRRD file (attached, or the detached data
    file of a .nhdr): gzip CRC-32 or bzip2 CRC, complete."""
    head, _ = _text_header(p)
    cut = head.find(b"\n\n")
    if cut < 0 and _suffix(p) == ".nhdr":
        cut = len(head)  # a detached header is the whole file
    if cut < 0:
        return  # no complete header in the first 64 kB: leave it to the reader
    fields = {}
    for line in head[:cut].decode("latin-1").splitlines()[1:]:
        if line.startswith("#") or ":" not in line or ":=" in line:
            continue
        key, _, value = line.partition(":")
        fields[key.strip().lower()] = value.strip()
    enc = fields.get("encoding", "raw").lower()
    named = fields.get("data file") or fields.get("datafile")
    if named and " " not in named and not named.upper().startswith("LIST") and not (p.parent / named).is_file():
        raise InputError(f"{p}: its data file {named} is missing")
    if enc not in ("gzip", "gz", "bzip2", "bz2"):
        return
    if int(fields.get("line skip", "0") or 0) or int(fields.get("byte skip", "0") or 0):
        return  # unusual layouts: leave them to the reader
    data_file = fields.get("data file") or fields.get("datafile")
    if data_file:
        if " " in data_file or data_file.upper().startswith("LIST"):
            return  # several data files
        path, offset = p.parent / data_file, 0
        if not path.is_file():
            raise InputError(f"{p}: its data file {data_file} is missing")
    else:
        path, offset = p, cut + 2
    if enc in ("gzip", "gz"):
        _inflate(path, offset, 16 + zlib.MAX_WBITS, p, "gzip-compressed voxel data")
        return
    import bz2

    d = bz2.BZ2Decompressor()
    try:
        with open(path, "rb") as fh:
            fh.seek(offset)
            while (chunk := fh.read(1 << 22)) and not d.eof:
                d.decompress(chunk)
    except (OSError, ValueError) as exc:
        raise InputError(f"{p}: corrupt bzip2-compressed voxel data ({exc}): the file is damaged") from None
    if not d.eof:
        raise InputError(f"{p}: truncated bzip2-compressed voxel data (the stream ends early)")


def _check_meta_stream(p: Path) -> None:
    """Verify the zlib-compressed voxel data of a MetaImage (.mha, or the data file of a
    .mhd): Adler-32, complete."""
    head, _ = _text_header(p)
    fields, data_at = {}, None
    pos = 0
    for raw in head.split(b"\n"):
        pos += len(raw) + 1
        line = raw.decode("latin-1")
        key, _, value = line.partition("=")
        fields[key.strip().lower()] = value.strip()
        if key.strip().lower() == "elementdatafile":
            data_at = pos
            break
    spacing = fields.get("elementspacing") or fields.get("elementsize")
    if spacing:
        try:
            values = [float(v) for v in spacing.split()]
        except ValueError:
            values = [float("nan")]
        if not all(math.isfinite(v) and v > 0 for v in values):
            raise InputError(f"{p}: impossible voxel spacing ({spacing}) mm in the MetaImage header (ElementSpacing "
                             "must be finite and positive)")
    if data_at is None or fields.get("compresseddata", "false").lower() != "true":
        return
    name = fields["elementdatafile"]
    if name.upper() == "LOCAL":
        path, offset = p, data_at
    elif " " in name or name.upper().startswith("LIST") or "%" in name:
        return
    else:
        path, offset = p.parent / name, 0
        if not path.is_file():
            raise InputError(f"{p}: its data file {name} is missing")
    _inflate(path, offset, zlib.MAX_WBITS, p, "zlib-compressed voxel data")


def _first_line(exc: BaseException) -> str:
    """The most informative single line of a library error message."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    for ln in lines:
        low = ln.lower()
        if "exception" in low and ":" in ln and "itk::" in ln:
            continue
        if low.startswith(("description:", "itk::error", "error:")) or "unable" in low or "could not" in low:
            return ln.split(":", 1)[-1].strip() if low.startswith("description:") else ln
    return lines[-1] if lines else type(exc).__name__


# ---------------------------------------------------------------------------------------
# DICOM


def _is_dicom_file(p: Path) -> bool:
    try:
        with open(p, "rb") as fh:
            head = fh.read(132)
    except OSError:
        return False
    return len(head) == 132 and head[128:132] == b"DICM"


def _read_header(f: Path):
    """The header of one DICOM file (pydicom dataset), or None when it is not DICOM."""
    import pydicom
    from pydicom.errors import InvalidDicomError

    try:
        # the pixel data are not read (deferred), only their length and place in the file
        return pydicom.dcmread(f, defer_size=256, specific_tags=_DICOM_TAGS)
    except InvalidDicomError:
        return None
    except Exception as exc:  # truncated or corrupt header
        if _is_dicom_file(f):
            raise InputError(f"{f}: unreadable or truncated DICOM file ({type(exc).__name__}: {_first_line(exc)})") from None
        return None


def _series_label(uid: str, hdrs: list) -> str:
    mod = str(getattr(hdrs[0][1], "Modality", "?") or "?")
    num = getattr(hdrs[0][1], "SeriesNumber", None)
    return f"{uid} (series {num}, {mod}, {len(hdrs)} slices)" if num is not None else f"{uid} ({mod}, {len(hdrs)} slices)"


def _load_dicom_dir(folder: Path, *, series: str | None, force: bool, member: Path | None = None) -> Volume:
    files = sorted(f for f in folder.rglob("*") if f.is_file()) if member is None else sorted(
        f for f in folder.iterdir() if f.is_file()
    )
    if not files:
        raise InputError(f"{folder}: empty folder (no files)")
    groups: dict[str, list] = {}
    incomplete: dict[str, list] = {}  # image slices without their geometry, by series
    not_dicom: list[Path] = []
    for f in files:
        ds = _read_header(f)
        if ds is None:
            not_dicom.append(f)
            continue  # not DICOM
        sop = getattr(getattr(ds, "file_meta", None), "MediaStorageSOPClassUID", None)
        is_image = sop is not None and "Image Storage" in str(getattr(sop, "name", ""))
        if "Rows" not in ds:
            if is_image:
                raise InputError(f"{f}: DICOM image file without its Rows tag (an incomplete or truncated header)")
            continue  # not an image slice (DICOMDIR, report, presentation state, other file)
        uid = str(getattr(ds, "SeriesInstanceUID", "") or "unknown")
        lacking = [t for t in _GEOMETRY_TAGS if t not in ds]
        if lacking:
            incomplete.setdefault(uid, []).append((f, lacking[0]))
            continue
        groups.setdefault(uid, []).append((f, ds))
    if "unknown" in groups and len(groups) > 1:
        raise InputError(f"{groups['unknown'][0][0]}: DICOM image slice without a SeriesInstanceUID beside other series "
                         "(it cannot be assigned to its series)")
    for uid, bad in incomplete.items():
        if uid in groups or not groups:
            f, tag = bad[0]
            raise InputError(f"{f}: DICOM image slice without {tag} (its geometry in the volume is unknown)")
    if not groups:
        images = [f.name for f in files if _suffix(f) in IMAGE_SUFFIXES]
        hint = f" (it holds {images[0]}: give that file as the input)" if images else ""
        raise InputError(f"{folder}: no DICOM image slices among its {len(files)} file(s){hint}")
    if member is not None and series is None:
        ds = _read_header(member)
        series = str(getattr(ds, "SeriesInstanceUID", "")) if ds is not None else None
    if series is not None:
        chosen = [u for u, h in groups.items() if u == series or str(getattr(h[0][1], "SeriesNumber", "")) == series]
        if len(chosen) != 1:
            avail = "; ".join(_series_label(u, h) for u, h in groups.items())
            what = "not found" if not chosen else "ambiguous"
            raise InputError(f"{folder}: series {series} {what}; available: {avail}")
        uid = chosen[0]
    else:
        ct = {u: h for u, h in groups.items() if str(getattr(h[0][1], "Modality", "")).upper() == "CT"}
        pool = ct if ct else groups
        if not ct and not force:
            avail = "; ".join(_series_label(u, h) for u, h in groups.items())
            raise InputError(f"{folder}: no CT series (found {avail}); use --force to load it anyway")
        uid = max(pool, key=lambda u: (len(pool[u]), u))
    hdrs = groups[uid]
    modality = str(getattr(hdrs[0][1], "Modality", "") or "unknown")
    if modality.upper() != "CT" and not force:
        raise InputError(f"{folder}: series {uid} has modality {modality}, not CT; use --force to load it anyway")
    sizes = np.array([f.stat().st_size for f, _ in hdrs])
    # files that are not DICOM but look like slices of the series (same size): damaged slices
    suspects = [f for f in not_dicom if abs(f.stat().st_size - float(np.median(sizes))) <= 0.1 * float(np.median(sizes))]
    return _read_series(folder, hdrs, force, suspects)


def _pixel_problem(f: Path, ds) -> str | None:
    """What is wrong with a slice's pixel data (missing, shorter than its size says,
    cut off by the end of the file), or None."""
    try:
        elem = ds.get_item(0x7FE00010, keep_deferred=True)
    except (KeyError, TypeError):
        elem = None
    if elem is None:
        return "no pixel data (PixelData tag missing)"
    length = getattr(elem, "length", None)
    if length is None:
        value = getattr(elem, "value", None)
        length = len(value) if value is not None else 0
    if length == 0xFFFFFFFF or getattr(elem, "is_undefined_length", False):
        return None  # encapsulated (compressed): left to the decoder
    try:
        rows, cols = int(ds.Rows), int(ds.Columns)
        spp = int(getattr(ds, "SamplesPerPixel", 1) or 1)
        bits = int(getattr(ds, "BitsAllocated", 16) or 16)
        frames = int(getattr(ds, "NumberOfFrames", 1) or 1)
    except (TypeError, ValueError):
        return "invalid Rows, Columns or BitsAllocated"
    expected = rows * cols * spp * frames * bits // 8
    if length < expected:
        return f"short pixel data ({length} of {expected} bytes for {rows} x {cols} pixels)"
    tell = getattr(elem, "value_tell", None)
    if tell is not None and tell + length > f.stat().st_size:
        return f"truncated pixel data ({max(f.stat().st_size - tell, 0)} of {length} bytes in the file)"
    return None


def _read_series(folder: Path, hdrs: list, force: bool, suspects: Sequence[Path] = ()) -> Volume:
    import SimpleITK as sitk

    multi = [f for f, ds in hdrs if int(getattr(ds, "NumberOfFrames", 1) or 1) > 1]
    if multi:
        raise InputError(f"{multi[0]}: multi-frame DICOM is not supported; export the series as single slices")
    for f, ds in hdrs:
        for tag, n in (("ImageOrientationPatient", 6), ("ImagePositionPatient", 3), ("PixelSpacing", 2)):
            try:
                v = [float(x) for x in ds.get(tag)]
            except (TypeError, ValueError):
                v = []
            if len(v) != n or not all(math.isfinite(x) for x in v):
                raise InputError(f"{f}: invalid {tag} {ds.get(tag)!r} (expected {n} finite numbers)")
        ps_f = [float(x) for x in ds.PixelSpacing]
        if min(ps_f) <= 0 or max(ps_f) > MAX_SPACING_MM:
            raise InputError(f"{f}: impossible PixelSpacing {_fmt3(ps_f)} mm (must be positive and under "
                             f"{MAX_SPACING_MM:g} mm)")
        bad = _pixel_problem(f, ds)
        if bad:
            raise InputError(f"{f}: unreadable DICOM slice: {bad}")
    try:
        iop_all = np.array([[float(v) for v in ds.ImageOrientationPatient] for _, ds in hdrs])
    except (AttributeError, ValueError, TypeError) as exc:
        raise InputError(f"{hdrs[0][0]}: missing or invalid ImageOrientationPatient ({exc})") from None
    # a localizer or another stack with its own orientation or size can share the
    # series: keep the largest stack of slices with one orientation and one size
    keys = [(tuple(np.round(o, 3)), int(ds.Rows), int(ds.Columns)) for o, (_, ds) in zip(iop_all, hdrs)]
    uniq, inv, counts = np.unique(np.array([str(k) for k in keys]), return_inverse=True, return_counts=True)
    keep = inv == int(np.argmax(counts))
    ignored = int((~keep).sum())
    hdrs = [h for h, k in zip(hdrs, keep) if k]
    first = hdrs[0][1]
    try:
        iop = iop_all[keep]
        ipp = np.array([[float(v) for v in ds.ImagePositionPatient] for _, ds in hdrs])
        ps = np.array([float(v) for v in first.PixelSpacing])
    except (AttributeError, ValueError, TypeError) as exc:
        raise InputError(f"{hdrs[0][0]}: missing or invalid geometry tags ({exc})") from None
    ps_all = np.array([[float(v) for v in ds.PixelSpacing] for _, ds in hdrs])
    odd = np.flatnonzero(np.abs(ps_all - ps).max(axis=1) > 1e-3 * ps.max())
    if odd.size:
        f = hdrs[int(odd[0])][0]
        raise InputError(f"{f}: PixelSpacing {_fmt3(ps_all[odd[0]])} mm differs from the series' {_fmt3(ps)} mm")
    row, col = iop[0, :3], iop[0, 3:]
    row, col = row / np.linalg.norm(row), col / np.linalg.norm(col)
    normal = np.cross(row, col)
    pos = ipp @ normal
    order = np.argsort(pos, kind="stable")
    pos, ipp = pos[order], ipp[order]
    files = [str(hdrs[i][0]) for i in order]
    n = len(files)
    if n < 2:
        raise InputError(f"{files[0]}: a single slice, a 2-D image; a 3-D CT volume is needed")
    gaps = np.diff(pos)
    if gaps.min() < 1e-3:
        j = int(gaps.argmin())
        raise InputError(f"{files[j + 1]}: duplicate slice position {pos[j]:.2f} mm along the slice normal")
    # in-plane drift of the slice origins = gantry tilt (sheared volume)
    drift = (ipp - ipp[0]) - np.outer(pos - pos[0], normal)
    if np.abs(drift).max() > 0.05 * max(ps.min(), 1e-3) + 1e-3:
        raise InputError(f"{folder}: slice positions are sheared (gantry tilt); resample the series first")
    dz = float(np.median(gaps))
    uneven = np.abs(gaps - dz) > max(0.01 * dz, 1e-3)
    resample = False
    if uneven.any():
        j = int(np.flatnonzero(uneven)[np.abs(gaps[uneven] - dz).argmax()])
        missing = gaps[j] / dz - 1
        kind = f"{missing:.0f} missing slice(s)" if gaps[j] > dz and abs(missing - round(missing)) < 0.05 else "uneven slice spacing"
        if suspects:
            raise InputError(f"{suspects[0]}: not a readable DICOM file (a damaged slice?); without it the series has "
                             f"{kind} at {pos[j]:.2f}..{pos[j + 1]:.2f} mm")
        if not force:
            raise InputError(
                f"{folder}: {kind}: gap of {gaps[j]:.2f} mm between slices at {pos[j]:.2f} and {pos[j + 1]:.2f} mm "
                f"(spacing {dz:.2f} mm elsewhere); use --force to resample"
            )
        resample = True
    reader = sitk.ImageSeriesReader()
    reader.SetFileNames(files)
    reader.SetOutputPixelType(sitk.sitkFloat32)
    warn = sitk.ProcessObject.GetGlobalWarningDisplay()
    sitk.ProcessObject.SetGlobalWarningDisplay(False)
    try:
        img = reader.Execute()
    except RuntimeError as exc:
        bad = _find_unreadable(files)
        raise InputError(f"{bad or folder}: unreadable or truncated DICOM pixel data ({_first_line(exc)})") from None
    finally:
        sitk.ProcessObject.SetGlobalWarningDisplay(warn)
    hu = sitk.GetArrayFromImage(img)
    if hu.shape[0] != n:
        raise InputError(f"{folder}: read {hu.shape[0]} slices from {n} files (multi-frame files are not supported)")
    meta = {"source_format": "dicom"}
    for kw, key in DICOM_METADATA.items():
        v = getattr(first, kw, None)
        if isinstance(v, (float, int)):  # DS / IS values
            meta[key] = f"{float(v):g}"
        elif v is not None and str(v).strip():
            meta[key] = str(v).strip()
    meta["rows"], meta["columns"] = str(int(first.Rows)), str(int(first.Columns))
    if resample:
        hu, n_new = _resample_slices(hu, pos - pos[0], dz)
        meta["resampled"] = f"{n} slices with uneven spacing resampled to {n_new} at {dz:.3f} mm"
    meta["number_of_slices"] = str(hu.shape[0])
    if ignored:
        meta["ignored_slices"] = f"{ignored} slice(s) with another orientation or size (e.g. a localizer)"
    return Volume(
        hu=hu,
        spacing=(ps[1], ps[0], dz),
        origin=ipp[0],
        direction=np.stack([row, col, normal], axis=1),
        metadata=meta,
    )


def _find_unreadable(files: list[str]) -> str | None:
    import SimpleITK as sitk

    for f in files:
        try:
            sitk.ReadImage(f, sitk.sitkFloat32)
        except RuntimeError:
            return f
    return None


def _resample_slices(hu: np.ndarray, z: np.ndarray, dz: float) -> tuple[np.ndarray, int]:
    """Linear interpolation of slices at positions ``z`` (ascending) onto a ``dz`` grid."""
    n_new = int(np.floor(z[-1] / dz + 1e-6)) + 1
    zn = dz * np.arange(n_new)
    i1 = np.clip(np.searchsorted(z, zn, side="right"), 1, len(z) - 1)
    i0 = i1 - 1
    w = ((zn - z[i0]) / (z[i1] - z[i0])).astype(np.float32)[:, None, None]
    return (1 - w) * hu[i0] + w * hu[i1], n_new


# ---------------------------------------------------------------------------------------
# saving


def save_volume(volume: Volume, path: str | os.PathLike, *, overwrite: bool = False) -> Path:
    """Write ``volume`` as .nii, .nii.gz, .nrrd or .mha (by suffix) with geometry only.

    No metadata is written (nothing identifying can leak). Values are stored as int16
    when they are all integers within range, else float32. The file appears only when
    complete (:func:`craniosim.output.output_file`); an existing file is replaced only
    with ``overwrite``.

    Parameters
    ----------
    volume : Volume
        The volume.
    path : str or os.PathLike
        The output file.
    overwrite : bool
        Replace an existing file.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    InputError
        For an unsupported suffix.
    OutputError
        For an existing file (without ``overwrite``) or a failed write.
    """
    import SimpleITK as sitk

    p = Path(path)
    suffix = _suffix(p)
    if suffix not in SAVE_SUFFIXES:
        raise InputError(f"{p}: unsupported output type (use {', '.join(SAVE_SUFFIXES)})")
    hu = volume.hu
    lo, hi = (float(hu.min()), float(hu.max())) if hu.size else (0.0, 0.0)
    if -32768 <= lo and hi <= 32767 and np.array_equal(hu, np.round(hu)):
        arr = hu.astype(np.int16)
    else:
        arr = np.ascontiguousarray(hu, dtype=np.float32)
    img = sitk.GetImageFromArray(arr)
    img.SetSpacing([float(v) for v in volume.spacing])
    img.SetOrigin([float(v) for v in volume.origin])
    img.SetDirection([float(v) for v in volume.direction.ravel()])
    with output_file(p, overwrite=overwrite) as tmp:
        try:
            with _native_output([]):
                sitk.WriteImage(img, str(tmp), useCompression=suffix != ".nii")
        except RuntimeError as exc:
            raise OSError(errno.EIO, _first_line(exc)) from None
        if not tmp.is_file():
            raise OSError(errno.EIO, "the image writer wrote nothing")
    return p
