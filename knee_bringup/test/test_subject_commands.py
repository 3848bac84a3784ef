"""One subject file for every command: the file `knee subject` writes is read by `knee angles
--subject` (knee_mocap), `knee simulate --subject` (knee_model via knee_orthosis_ctrl) and
`knee fit --subject` (knee_bringup.fitting), all on real bundled files."""
from __future__ import annotations

import csv
import dataclasses
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

import knee_mocap.subject as mocap_subject
import knee_model.subject as model_subject
from knee_bringup.cli import main
from knee_bringup.fitting.subject import Subject, load_subject
from knee_mocap.recording import load_recording
from knee_mocap.subject import from_processing

REPO = Path(__file__).resolve().parents[2]
DATA = REPO / 'knee_mocap' / 'knee_mocap' / 'data'
STATIC = DATA / 'PiG_Calibration3_FF.c3d'
WALK = DATA / 'PiG_Motion3_FF.c3d'


@pytest.fixture(scope='module')
def subject_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp('subject') / 'subject.yaml'
    assert main(['subject', str(STATIC), '--out', str(out)]) == 0
    return out


def _angles(path: Path) -> dict[str, np.ndarray]:
    with path.open(newline='') as fh:
        rows = list(csv.DictReader(fh))
    return {k: np.array([float(r[k]) if r[k] else np.nan for r in rows]) for k in rows[0]}


def test_knee_angles_with_the_subject_file_equals_the_c3d_processing(subject_file: Path,
                                                                      tmp_path: Path) -> None:
    """PiG angles of the bundled walk with the `knee subject` file of its static trial equal those
    with the walk's own PROCESSING values: the numbers are the same (leg length 920 mm, knee width
    102 mm, ankle width 70 mm, ASIS-trochanter 69.9 mm, torsions 0) except the inter-ASIS
    distance, 245.244 mm in the static trial against 245.236 mm in the walk."""
    assert main(['angles', str(WALK), '--out', str(tmp_path / 'own')]) == 0
    assert main(['angles', str(WALK), '--subject', str(subject_file), '--out',
                 str(tmp_path / 'file')]) == 0
    own, fromfile = _angles(tmp_path / 'own' / 'angles.csv'), _angles(tmp_path / 'file' / 'angles.csv')
    assert list(own) == list(fromfile) and len(own['time_s']) == len(fromfile['time_s']) == 293
    for col in own:
        assert np.array_equal(np.isnan(own[col]), np.isnan(fromfile[col])), col
        assert np.nanmax(np.abs(own[col] - fromfile[col])) <= 0.01, col   # deg (CSV: 1e-4)
    assert (tmp_path / 'own' / 'events.csv').read_text() == (tmp_path / 'file' / 'events.csv').read_text()
    # and the file is what is used: a 130 mm knee moves the chord knee centre, the angles change
    doc = yaml.safe_load(subject_file.read_text())
    doc['subject']['left']['knee_width_m'] = 0.130
    wide = tmp_path / 'wide.yaml'
    wide.write_text(yaml.safe_dump(doc))
    assert main(['angles', str(WALK), '--subject', str(wide), '--out', str(tmp_path / 'wide')]) == 0
    d = np.abs(_angles(tmp_path / 'wide' / 'angles.csv')['left_knee_flexion_deg'] - own['left_knee_flexion_deg'])
    assert 0.05 < np.nanmax(d) < 10.0


def test_subject_file_pig_measurements_are_the_processing_values(subject_file: Path,
                                                                  tmp_path: Path) -> None:
    """With the walk's inter-ASIS distance put in the file every Plug-in Gait number is the
    walk's PROCESSING value, and knee_mocap reads exactly from_processing's measurements."""
    walk = load_recording(WALK)
    doc = yaml.safe_load(subject_file.read_text())
    doc['subject']['inter_asis_m'] = walk.subject['InterAsisDistance'] / 1000.0
    same = tmp_path / 'same.yaml'
    same.write_text(yaml.safe_dump(doc))
    pig = mocap_subject.load_subject(same)
    # the file also records the static trial it came from (for cluster marker sets)
    assert pig.static_trial is not None and Path(pig.static_trial).name == 'PiG_Calibration3_FF.c3d'
    assert replace(pig, static_trial=None) == from_processing(walk.subject)
    # the fitting study's adapter goes through the same reader
    assert load_subject(same).pig_measurements() == pig


def test_the_subject_file_serves_every_reader(subject_file: Path) -> None:
    s = load_subject(subject_file)
    assert isinstance(s, Subject) and isinstance(s, model_subject.Subject)
    assert dataclasses.asdict(model_subject.load_subject(subject_file)) == dataclasses.asdict(s)
    pig = mocap_subject.load_subject(subject_file)
    for side in ('left', 'right'):
        leg, m = s.leg(side), pig.side(side)
        assert (m.leg_length_m, m.knee_width_m, m.ankle_width_m, m.asis_trochanter_m) == \
            (leg.leg_length_m, leg.knee_width_m, leg.ankle_width_m, leg.asis_trochanter_m)
    assert (pig.inter_asis_m, pig.body_mass_kg, pig.height_m) == (s.inter_asis_m, s.body_mass_kg,
                                                                  s.height_m)


def test_knee_mocap_skips_exactly_the_knee_models_fields() -> None:
    """knee_mocap cannot import knee_model, so it names the fields of the subject file that are
    the knee model's; they must be exactly knee_model.subject's beyond Plug-in Gait's."""
    pig_top = {f.name for f in dataclasses.fields(mocap_subject.SubjectMeasurements)}
    pig_leg = {f.name for f in dataclasses.fields(mocap_subject.SideMeasurements)}
    top = {f.name for f in dataclasses.fields(model_subject.Subject)}
    leg = {f.name for f in dataclasses.fields(model_subject.Leg)}
    assert set(mocap_subject.SUBJECT_FILE_MODEL_FIELDS) == top - pig_top
    assert set(mocap_subject.SUBJECT_FILE_MODEL_LEG_FIELDS) == leg - pig_leg
    assert mocap_subject.SUBJECT_FILE_KEY == model_subject.SUBJECT_KEY
