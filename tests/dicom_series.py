"""Writing DICOM CT series for tests (pydicom), with identifying tags to check they never leak."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pydicom.dataset import Dataset, FileMetaDataset
from pydicom.uid import CTImageStorage, ExplicitVRLittleEndian, MRImageStorage, generate_uid

from craniosim.volume import Volume

IDENTIFYING = {
    "PatientName": "Doe^Jane",
    "PatientID": "PID-9876543",
    "PatientBirthDate": "19700101",
    "InstitutionName": "St Example Hospital",
    "ReferringPhysicianName": "House^Gregory",
    "PerformingPhysicianName": "Grey^Meredith",
    "AccessionNumber": "ACC-1234567",
    "StudyDate": "20240229",
    "StudyInstanceUID": "1.2.826.0.1.3680043.8.498.111",
}



def write_series(
    vol: Volume,
    folder: Path,
    *,
    slope: float = 1.0,
    intercept: float = -1024.0,
    modality: str = "CT",
    series_uid: str | None = None,
    series_number: int = 1,
    positions: np.ndarray | None = None,
    rng: np.random.Generator | None = None,
    identifying: bool = True,
) -> str:
    """Write ``vol`` as one DICOM file per k-slice, names shuffled; returns the series UID."""
    folder.mkdir(parents=True, exist_ok=True)
    uid = series_uid or generate_uid()
    d = vol.direction
    n = vol.hu.shape[0]
    if positions is None:
        positions = vol.origin[None, :] + np.outer(np.arange(n) * vol.spacing[2], d[:, 2])
    raw = np.round((vol.hu - intercept) / slope)
    assert raw.min() >= 0 and raw.max() < 65536
    names = (rng or np.random.default_rng(0)).permutation(n)
    for k in range(n):
        meta = FileMetaDataset()
        meta.MediaStorageSOPClassUID = CTImageStorage if modality == "CT" else MRImageStorage
        meta.MediaStorageSOPInstanceUID = generate_uid()
        meta.TransferSyntaxUID = ExplicitVRLittleEndian
        ds = Dataset()
        ds.file_meta = meta
        ds.SOPClassUID = meta.MediaStorageSOPClassUID
        ds.SOPInstanceUID = meta.MediaStorageSOPInstanceUID
        ds.Modality = modality
        ds.SeriesInstanceUID = uid
        ds.SeriesNumber = series_number
        ds.FrameOfReferenceUID = "1.2.826.0.1.3680043.8.498.222"
        ds.InstanceNumber = int(names[k]) + 1
        ds.Manufacturer = "ACME"
        ds.ManufacturerModelName = "Tomo 3000"
        ds.SeriesDescription = "Head 2.0"
        ds.KVP = 120
        ds.SliceThickness = float(vol.spacing[2])
        if identifying:
            for key, val in IDENTIFYING.items():
                setattr(ds, key, val)
        ds.ImagePositionPatient = [round(float(v), 6) for v in positions[k]]
        ds.ImageOrientationPatient = [round(float(v), 8) for v in (*d[:, 0], *d[:, 1])]
        ds.PixelSpacing = [float(vol.spacing[1]), float(vol.spacing[0])]
        ds.Rows, ds.Columns = vol.hu.shape[1], vol.hu.shape[2]
        ds.SamplesPerPixel = 1
        ds.PhotometricInterpretation = "MONOCHROME2"
        ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 16, 16, 15, 0
        ds.RescaleSlope, ds.RescaleIntercept = slope, intercept
        ds.PixelData = raw[k].astype("<u2").tobytes()
        ds.save_as(folder / f"IM{names[k]:05d}", enforce_file_format=True)
    return uid
