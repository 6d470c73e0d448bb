#!/usr/bin/env python3
"""Reads DICOM files with pydicom (an independent reader) and prints, as JSON, what the
integration test checks: the identifying tags, the image geometry and calibration, and the
structured report's content tree (numbers with their method, codes, texts).

Usage: read.py FILE...  (prints {"FILE": {...}, ...})
"""
import json
import sys

import pydicom


def code(seq):
    return [f"{c.CodeValue}|{c.CodingSchemeDesignator}|{c.CodeMeaning}" for c in seq]


def content(items):
    out = []
    for item in items:
        entry = {
            "relationship": item.RelationshipType,
            "type": item.ValueType,
            "concept": code(item.ConceptNameCodeSequence)[0],
        }
        if item.ValueType == "NUM":
            value = item.MeasuredValueSequence[0]
            entry["value"] = float(value.NumericValue)
            entry["units"] = code(value.MeasurementUnitsCodeSequence)[0]
        elif item.ValueType == "CODE":
            entry["value"] = code(item.ConceptCodeSequence)[0]
        elif item.ValueType == "TEXT":
            entry["value"] = str(item.TextValue)
        elif item.ValueType == "UIDREF":
            entry["value"] = str(item.UID)
        elif item.ValueType == "IMAGE":
            entry["value"] = str(item.ReferencedSOPSequence[0].ReferencedSOPInstanceUID)
        if "ContentSequence" in item:
            entry["children"] = content(item.ContentSequence)
        out.append(entry)
    return out


def read(path):
    ds = pydicom.dcmread(path)
    r = {
        "transfer_syntax": str(ds.file_meta.TransferSyntaxUID),
        "sop_class": str(ds.SOPClassUID),
        "sop_instance": str(ds.SOPInstanceUID),
        "study": str(ds.StudyInstanceUID),
        "series": str(ds.SeriesInstanceUID),
        "patient_id": str(ds.PatientID),
        "patient_name": str(ds.PatientName),
        "modality": ds.Modality,
        "study_date": ds.StudyDate,
        "charset": ds.SpecificCharacterSet,
    }
    if "PixelData" in ds:
        r.update(
            rows=ds.Rows,
            columns=ds.Columns,
            samples=ds.SamplesPerPixel,
            photometric=ds.PhotometricInterpretation,
            frames=int(ds.get("NumberOfFrames", 1)),
            pixel_bytes=len(ds.PixelData),
            burned_in=ds.get("BurnedInAnnotation"),
            image_type=list(ds.ImageType),
            delta_x_cm=float(ds.SequenceOfUltrasoundRegions[0].PhysicalDeltaX),
            delta_y_cm=float(ds.SequenceOfUltrasoundRegions[0].PhysicalDeltaY),
            frame_time_ms=float(ds.FrameTime) if "FrameTime" in ds else None,
        )
    if ds.Modality == "SR":
        r.update(
            title=code(ds.ConceptNameCodeSequence)[0],
            completion=ds.CompletionFlag,
            content=content(ds.ContentSequence),
            evidence=[
                str(sop.ReferencedSOPInstanceUID)
                for study in ds.get("PertinentOtherEvidenceSequence", [])
                for series in study.ReferencedSeriesSequence
                for sop in series.ReferencedSOPSequence
            ],
        )
    return r


if __name__ == "__main__":
    print(json.dumps({path: read(path) for path in sys.argv[1:]}, indent=1))
