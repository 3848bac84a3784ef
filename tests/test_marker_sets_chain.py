"""A recording in another marker set runs through `knee simulate` and `knee fit` as a Plug-in
Gait one does (issue 13, section 3): the Stanford / Rajagopal set with its medial landmarks only
in the static trial, which the subject file records, and a MoCap Toolbox .mat file."""
from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import scipy.io as sio

from knee_bringup.fitting.evaluate import load_gait_cases
from knee_bringup.fitting.subject import load_subject, subject_from_static, write_subject
from knee_mocap.angles import compute_knee_angles
from knee_mocap.readers.trc import write_trc
from knee_mocap.recording import load_recording
from knee_mocap.synthetic_sets import set_markers, toolbox_struct
from knee_orthosis_ctrl.closed_loop import simulate

DATA = Path(__file__).resolve().parent / 'data' / 'vicon-pig-walk'
WALK = DATA / 'PiG_Motion3_FF.c3d'
STATIC = DATA / 'PiG_Calibration3_FF.c3d'


@pytest.fixture(scope='module')
def files(tmp_path_factory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp('sets')
    walk, static = load_recording(WALK), load_recording(STATIC)
    out = {
        'walk': write_trc(tmp / 'raj_walk.trc', set_markers(walk, 'rajagopal', False), 100.0),
        'static': write_trc(tmp / 'raj_static.trc', set_markers(static, 'rajagopal', True),
                            static.rate_hz),
        'mat': tmp / 'toolbox.mat',
    }
    sio.savemat(out['mat'], {'walk1': toolbox_struct(
        set_markers(walk, 'mocap_toolbox', False, leave_out=('HJC',)), 100.0, 'walk1')})
    # the subject of the static trial, recording the Rajagopal-set static trial
    subj = dataclasses.replace(subject_from_static(static), static_trial=str(out['static']))
    out['subject'] = write_subject(subj, tmp / 'me.yaml')
    return out


def test_simulate_a_cluster_set_with_the_subjects_static(files, tmp_path) -> None:
    pig = compute_knee_angles(load_recording(WALK))
    res = simulate('healthy', files['walk'], tmp_path / 'run', side='left', compile=False,
                   t_end_s=0.6, subject=files['subject'])
    assert res is not None
    summary = json.loads((tmp_path / 'run' / 'summary.json').read_text())
    assert summary['input'] == str(files['walk'])
    with open(tmp_path / 'run' / 'timeseries.csv', encoding='utf-8') as fh:
        rows = list(csv.DictReader(fh))
    t = np.array([float(r['time_s']) for r in rows])
    ref = np.array([float(r['reference_knee_flexion_deg']) for r in rows])
    # the reference the controller tracked is the walk's Plug-in Gait knee (midpoint + CAST)
    expect = np.interp(t, pig.time_s, np.degrees(pig.flexion_rad['left']))
    assert float(np.max(np.abs(ref - expect))) < 1.0
    assert np.all(np.isfinite([float(r['knee_flexion_deg']) for r in rows]))


def test_simulate_a_mocap_toolbox_file(tmp_path, files) -> None:
    simulate('healthy', files['mat'], tmp_path / 'run', side='right', compile=False, t_end_s=0.3)
    with open(tmp_path / 'run' / 'timeseries.csv', encoding='utf-8') as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) > 10 and all(np.isfinite(float(r['knee_flexion_deg'])) for r in rows)


def test_fit_reads_the_set_through_the_subject(files) -> None:
    subject = load_subject(files['subject'])
    assert subject.static_trial == str(files['static'])
    cases = load_gait_cases([files['walk']], subject, sides=['left', 'right'], stance=False)
    pig = compute_knee_angles(load_recording(WALK))
    assert {c.side for c in cases} == {'left', 'right'}
    for case in cases:
        d = np.degrees(case.flexion_rad - pig.flexion_rad[case.side])
        assert float(np.sqrt(np.nanmean(d ** 2))) < 0.25
