"""`knee subject`: subject parameters from static trials (real C3D files), missing values asked
by name (pty) or a one-line error, the subject YAML."""
import math
import os
import pty
import select
import subprocess
import sys
from pathlib import Path

import ezc3d
import numpy as np
import pytest
import yaml

from knee_bringup.fitting.subject import (SubjectFileError, load_subject, subject_from_static,
                                          write_subject)
from knee_mocap.recording import load_recording
from knee_model.params import WINTER_SHANK_MASS_PER_BODY_MASS, WINTER_THIGH_LENGTH_PER_HEIGHT

REPO = Path(__file__).resolve().parents[2]
BUNDLED_STATIC = REPO / 'knee_mocap' / 'knee_mocap' / 'data' / 'PiG_Calibration3_FF.c3d'
STAIRS_STATIC = REPO / 'tests' / 'data' / 'vicon-nexus-stairs' / 'Static_trial.c3d'   # tests/data/PROVENANCE.md
KNEE = [sys.executable, '-m', 'knee_bringup.cli']


@pytest.mark.parametrize('path, mass, height', [(BUNDLED_STATIC, 74.0, 1.76), (STAIRS_STATIC, 85.0, 1.679)])
def test_static_trial_gives_joint_centre_segment_lengths(path, mass, height):
    rec = load_recording(path)
    s = subject_from_static(rec)
    assert s.body_mass_kg == mass and s.height_m == pytest.approx(height)
    for side, p in (('left', 'L'), ('right', 'R')):
        leg = s.leg(side)
        # Vicon's own Plug-in Gait output: femur origin (FEO) = knee joint centre, tibia origin
        # (TIO) = ankle joint centre; our chord-function centres reproduce the distance to 0.1 mm
        vicon_shank = np.nanmean(np.linalg.norm(rec.markers[p + 'FEO'] - rec.markers[p + 'TIO'], axis=1))
        assert leg.shank_length_m == pytest.approx(vicon_shank, abs=1e-4)
        # thigh (Davis hip centre to knee centre) within 10 % of Winter's 0.245 H (ANCHORS.md)
        assert leg.thigh_length_m == pytest.approx(WINTER_THIGH_LENGTH_PER_HEIGHT * height, rel=0.10)
        assert leg.knee_width_m == pytest.approx(rec.subject[p + 'KneeWidth'] / 1000.0)
        assert leg.ankle_width_m == pytest.approx(rec.subject[p + 'AnkleWidth'] / 1000.0)
    # the knee model scaled to the subject: measured segment lengths, Winter masses
    kp = s.knee_params('left')
    assert kp.tibia_length_m == s.left.shank_length_m and kp.femur_length_m == s.left.thigh_length_m
    assert kp.tibia_mass_kg == pytest.approx(WINTER_SHANK_MASS_PER_BODY_MASS * mass)


def test_subject_yaml_round_trip_and_no_overwrite(tmp_path):
    s = subject_from_static(load_recording(BUNDLED_STATIC))
    p = write_subject(s, tmp_path / 'subject.yaml')
    assert load_subject(p) == s
    with pytest.raises(FileExistsError, match='not overwritten'):
        write_subject(s, p)


@pytest.mark.parametrize('edit, field', [
    (lambda d: d['subject'].pop('body_mass_kg'), 'subject.body_mass_kg'),
    (lambda d: d['subject']['left'].pop('shank_length_m'), 'subject.left.shank_length_m'),
    (lambda d: d['subject']['right'].update(knee_width_m='wide'), 'subject.right.knee_width_m'),
    (lambda d: d['subject'].update(height_m=17.6), 'height_m'),
    (lambda d: d['subject'].update(shoe_size=42), 'subject.shoe_size'),
])
def test_bad_subject_files_name_the_field(tmp_path, edit, field):
    s = subject_from_static(load_recording(BUNDLED_STATIC))
    doc = s.as_yaml_dict()
    edit(doc)
    p = tmp_path / 's.yaml'
    p.write_text(yaml.safe_dump(doc), encoding='utf-8')
    with pytest.raises(SubjectFileError) as exc:
        load_subject(p)
    assert field in str(exc.value) and str(p) in str(exc.value) and '\n' not in str(exc.value)


@pytest.fixture
def static_without_mass(tmp_path) -> Path:
    """The bundled static trial with PROCESSING Bodymass = 0 (Vicon's 'not measured')."""
    c = ezc3d.c3d(str(BUNDLED_STATIC))
    c['parameters']['PROCESSING']['Bodymass']['value'] = [0.0]
    out = tmp_path / 'no_mass.c3d'
    c.write(str(out))
    return out


def test_missing_value_is_asked_for_by_name(static_without_mass):
    asked = []

    def ask(field, prompt):
        asked.append((field, prompt))
        return 71.5
    s = subject_from_static(load_recording(static_without_mass), ask=ask)
    assert [a[0] for a in asked] == ['body_mass_kg']
    assert 'kg' in asked[0][1] and 'Bodymass' in asked[0][1]
    assert s.body_mass_kg == 71.5
    with pytest.raises(SubjectFileError, match="'body_mass_kg'"):
        subject_from_static(load_recording(static_without_mass))


def test_cli_without_a_terminal_fails_naming_the_missing_field(static_without_mass, tmp_path):
    out = tmp_path / 'subject.yaml'
    r = subprocess.run(KNEE + ['subject', str(static_without_mass), '--out', str(out)],
                       stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and 'body_mass_kg' in lines[0] and 'Bodymass' in lines[0]
    assert not out.exists()


def test_cli_on_a_terminal_prompts_for_the_missing_field(static_without_mass, tmp_path):
    out = tmp_path / 'subject.yaml'
    pid, fd = pty.fork()
    if pid == 0:   # child: the real command line on the pty
        os.execv(sys.executable, KNEE + ['subject', str(static_without_mass), '--out', str(out)])
    buf = b''
    answered = False
    while True:
        r, _, _ = select.select([fd], [], [], 60)
        if not r:
            break
        try:
            chunk = os.read(fd, 4096)
        except OSError:
            break
        if not chunk:
            break
        buf += chunk
        if not answered and b'body_mass_kg' in buf:
            os.write(fd, b'not-a-number\n')
            os.write(fd, b'68.5\n')
            answered = True
    _, status = os.waitpid(pid, 0)
    os.close(fd)
    text = buf.decode(errors='replace')
    assert answered, text
    assert os.waitstatus_to_exitcode(status) == 0, text
    assert 'not a number' in text
    assert load_subject(out).body_mass_kg == 68.5
    assert math.isclose(load_subject(out).height_m, 1.76)
