"""`knee simulate --subject`: the plant is the subject's knee (personalised KneeParams for the
simulated side), ``--params`` model_node fields win, the run records the subject.

The subject file is made by the real `knee subject` from the bundled static trial
(knee_mocap/knee_mocap/data/PiG_Calibration3_FF.c3d: 74 kg, 1.76 m).
"""
from __future__ import annotations

import json
from pathlib import Path

import casadi as ca
import pytest
import yaml
from knee_bringup.cli import main
from knee_model import inputs

from knee_model.params import (WINTER_FOOT_MASS_PER_BODY_MASS, WINTER_SHANK_LENGTH_PER_HEIGHT,
                               WINTER_SHANK_MASS_PER_BODY_MASS, default_params)
from knee_model.subject import load_subject
from knee_orthosis_ctrl.closed_loop import build_model

REPO = Path(__file__).resolve().parents[2]
STATIC = REPO / 'knee_mocap' / 'knee_mocap' / 'data' / 'PiG_Calibration3_FF.c3d'


@pytest.fixture(scope='module')
def subject_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp('subject') / 'subject.yaml'
    assert main(['subject', str(STATIC), '--out', str(out)]) == 0
    return out


def _scaled_subject(src: Path, dst: Path, k_height: float, k_mass: float) -> Path:
    """The same person scaled: height and every measured length by ``k_height``, mass by
    ``k_mass`` (a geometrically similar subject)."""
    doc = yaml.safe_load(src.read_text())
    s = doc['subject']
    s['name'] = 'scaled'
    s['height_m'] *= k_height
    s['body_mass_kg'] *= k_mass
    for side in ('left', 'right'):
        for f in ('thigh_length_m', 'shank_length_m'):
            s[side][f] *= k_height
    dst.write_text(yaml.safe_dump(doc, sort_keys=False))
    return dst


def _inertia_and_gravity(knee, q: float) -> tuple[float, float]:
    """Generalised inertia (kg m^2) and static generalised force (N m) of the passive knee at
    flexion ``q`` with the femur still and vertical."""
    qs = ca.SX.sym('q')
    f = ca.Function('f', [qs], [knee.mass_sx(qs), knee.passive_force_sx(qs, 0.0, ca.DM(inputs.zeros()))])
    m, g = f(q)
    return float(m), float(g)


def test_subject_sets_the_plant_masses_and_lengths(subject_file: Path, tmp_path: Path) -> None:
    s = load_subject(subject_file)
    base = default_params()
    for side in ('left', 'right'):
        kp = build_model('healthy', subject=subject_file, side=side).params
        leg = s.leg(side)
        # measured segment lengths of that side, Winter 2009 masses (ANCHORS.md "Anthropometry")
        assert kp.femur_length_m == leg.thigh_length_m and kp.tibia_length_m == leg.shank_length_m
        assert kp.tibia_mass_kg == pytest.approx(WINTER_SHANK_MASS_PER_BODY_MASS * 74.0, rel=1e-12)
        assert kp.foot_mass_kg == pytest.approx(WINTER_FOOT_MASS_PER_BODY_MASS * 74.0, rel=1e-12)
        # the linkage scales with Winter's shank length 0.246 H against the thesis tibia
        k_len = WINTER_SHANK_LENGTH_PER_HEIGHT * 1.76 / base.tibia_length_m
        assert kp.condyle_radius_m == pytest.approx(base.condyle_radius_m * k_len, rel=1e-12)
    assert build_model('healthy', subject=subject_file, side='left').params != \
        build_model('healthy', subject=subject_file, side='right').params   # 399.9 / 393.9 mm thighs

    # a geometrically similar subject 0.9 x as tall and 0.7 x as heavy: the orthosis-mode plant's
    # knee has 0.7 * 0.9^2 the inertia and 0.7 * 0.9 the gravity moment (dimensional analysis),
    # and its masses are Winter's for 0.7 x the mass
    small = _scaled_subject(subject_file, tmp_path / 'small.yaml', 0.9, 0.7)
    ref = build_model('orthosis', subject=subject_file, side='left')
    other = build_model('orthosis', subject=small, side='left')
    assert other.knee_params.tibia_mass_kg == pytest.approx(0.7 * ref.knee_params.tibia_mass_kg, rel=1e-12)
    assert other.knee_params.tibia_length_m == pytest.approx(0.9 * ref.knee_params.tibia_length_m, rel=1e-12)
    for q in (0.3, 1.0):
        m_ref, g_ref = _inertia_and_gravity(ref.knee, q)
        m_oth, g_oth = _inertia_and_gravity(other.knee, q)
        assert m_oth / m_ref == pytest.approx(0.7 * 0.9 ** 2, rel=1e-9)
        assert g_oth / g_ref == pytest.approx(0.7 * 0.9, rel=1e-9)
    # and without a subject the plant is the package default (the thesis knee)
    assert build_model('orthosis').knee_params == base


def test_params_model_node_fields_win_over_the_subject(subject_file: Path, tmp_path: Path) -> None:
    params = tmp_path / 'p.yaml'
    params.write_text('model_node:\n  ros__parameters:\n    tibia_mass_kg: 5.0\n'
                      '    patellar_ligament_length_m: 0.048\n')
    kp = build_model('healthy', params, subject=subject_file, side='left').params
    personal = load_subject(subject_file).knee_params('left')
    assert kp.tibia_mass_kg == 5.0 and kp.patellar_ligament_length_m == 0.048   # as given, unscaled
    assert kp.replace(tibia_mass_kg=personal.tibia_mass_kg,
                      patellar_ligament_length_m=personal.patellar_ligament_length_m) == personal


def test_simulate_with_subject_on_the_bundled_walk(subject_file: Path, tmp_path: Path,
                                                   capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / 'run'
    rc = main(['simulate', '--mode', 'healthy', '--subject', str(subject_file), '--out', str(out),
               '--no-compile'])
    printed = capsys.readouterr().out
    assert rc == 0
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['subject'] == {'name': 'PiG_Calibration3_FF', 'file': str(subject_file),
                                  'origin': 'file'}
    assert summary['cycles'] == 2 and summary['solver_failures'] == 0
    # the personalised knee is tracked as well as the default one (<= 1.5 deg, test_simulate_cli)
    assert summary['knee_rmse_deg'] <= 1.5
    assert 'PiG_Calibration3_FF' in printed


def test_bad_subject_file_is_a_one_line_error(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    bad = tmp_path / 'bad.yaml'
    bad.write_text('subject:\n  name: x\n  body_mass_kg: 74\n')
    rc = main(['simulate', '--subject', str(bad), '--out', str(tmp_path / 'r'), '--no-compile'])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and 'bad.yaml' in err[0] and 'subject.left' in err[0]
    assert not (tmp_path / 'r').exists()
