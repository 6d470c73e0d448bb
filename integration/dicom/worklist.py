#!/usr/bin/env python3
"""Writes Modality Worklist files with pydicom (an independent writer), as a worklist SCP such as
Orthanc's Modality Worklists plugin reads them: one DICOM Part-10 file per scheduled procedure
step, Media Storage SOP Class 1.2.840.10008.5.1.4.31, Explicit VR Little Endian, UTF-8
(ISO_IR 192), the step's keys inside the Scheduled Procedure Step Sequence (0040,0100).

Usage: worklist.py OUT_DIR JSON_ITEMS
  JSON_ITEMS: a JSON list of objects with the fields of aorta_dicom::worklist::WorklistItem
  (patient_name, patient_id, issuer_of_patient_id, birth_date, sex, accession_number,
  requested_procedure_id, requested_procedure_description, study_instance_uid,
  scheduled_station_ae_title, scheduled_start_date, scheduled_start_time, modality,
  scheduled_procedure_step_id, scheduled_procedure_step_description); a missing field is empty.
Writes OUT_DIR/001.wl, 002.wl, … (one per item, in order) and prints their paths, one a line.
Exit status 2 (and the reason on stderr) on bad arguments.
"""
import json
import os
import sys

from pydicom.dataset import Dataset, FileMetaDataset
from pydicom.sequence import Sequence
from pydicom.uid import ExplicitVRLittleEndian, generate_uid

MODALITY_WORKLIST_FIND = "1.2.840.10008.5.1.4.31"

FIELDS = [
    "patient_name",
    "patient_id",
    "issuer_of_patient_id",
    "birth_date",
    "sex",
    "accession_number",
    "requested_procedure_id",
    "requested_procedure_description",
    "study_instance_uid",
    "scheduled_station_ae_title",
    "scheduled_start_date",
    "scheduled_start_time",
    "modality",
    "scheduled_procedure_step_id",
    "scheduled_procedure_step_description",
]


def worklist_file(item, path):
    step = Dataset()
    step.Modality = item.get("modality", "")
    step.ScheduledStationAETitle = item.get("scheduled_station_ae_title", "")
    step.ScheduledProcedureStepStartDate = item.get("scheduled_start_date", "")
    step.ScheduledProcedureStepStartTime = item.get("scheduled_start_time", "")
    step.ScheduledProcedureStepDescription = item.get("scheduled_procedure_step_description", "")
    step.ScheduledProcedureStepID = item.get("scheduled_procedure_step_id", "")

    ds = Dataset()
    ds.SpecificCharacterSet = "ISO_IR 192"
    ds.AccessionNumber = item.get("accession_number", "")
    ds.PatientName = item.get("patient_name", "")
    ds.PatientID = item.get("patient_id", "")
    ds.IssuerOfPatientID = item.get("issuer_of_patient_id", "")
    ds.PatientBirthDate = item.get("birth_date", "")
    ds.PatientSex = item.get("sex", "")
    ds.StudyInstanceUID = item.get("study_instance_uid", "")
    ds.RequestedProcedureDescription = item.get("requested_procedure_description", "")
    ds.ScheduledProcedureStepSequence = Sequence([step])
    ds.RequestedProcedureID = item.get("requested_procedure_id", "")

    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID = MODALITY_WORKLIST_FIND
    meta.MediaStorageSOPInstanceUID = generate_uid()
    meta.TransferSyntaxUID = ExplicitVRLittleEndian
    ds.file_meta = meta
    ds.save_as(path, enforce_file_format=True)


def main(argv):
    if len(argv) != 3:
        print(__doc__, file=sys.stderr)
        return 2
    out_dir, items = argv[1], json.loads(argv[2])
    if not isinstance(items, list) or not all(isinstance(i, dict) for i in items):
        print("JSON_ITEMS: not a list of objects", file=sys.stderr)
        return 2
    for n, item in enumerate(items):
        unknown = sorted(set(item) - set(FIELDS))
        if unknown:
            print(f"item {n + 1}: unknown fields {unknown}", file=sys.stderr)
            return 2
    os.makedirs(out_dir, exist_ok=True)
    for n, item in enumerate(items, start=1):
        path = os.path.join(out_dir, f"{n:03d}.wl")
        worklist_file(item, path)
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
