"""Marker sets and file layouts (issue 13): every built-in set on synthetic files made from the
bundled walk's joint centres, a user-written set, MoCap Toolbox .mat structures, a Nexus CSV
without subject measurements, and the real OpenSim Rajagopal walk against OpenSim 4.6's IK."""
from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.io as sio

from conftest import DATA, PIG_STATIC, PIG_WALK
from knee_mocap.angles import compute_knee_angles
from knee_mocap.errors import ConfigError, FormatError, MarkerError, SubjectError
from knee_mocap.landmarks import cluster_poses, functional_centre, rebuild, static_positions
from knee_mocap.markersets import builtin_sets, load_marker_set, recognise
from knee_mocap.readers.nexus_csv import write_nexus_csv
from knee_mocap.readers.trc import write_trc
from knee_mocap.recording import Recording, config_dir, load_recording
from knee_mocap.subject import load_subject
from knee_mocap.synthetic_sets import set_markers, toolbox_struct

RAJAGOPAL = DATA / 'opensim-rajagopal-walk'
RAJ_WALK = RAJAGOPAL / 'ExpData' / 'motion_capture_walk.trc'
RAJ_STATIC = RAJAGOPAL / 'ExpData' / 'static_walk_1.trc'
IK_REFERENCE = RAJAGOPAL / 'reference' / 'ik_knee_angle.csv'
KNEE = Path(sys.executable).with_name('knee')


def rmse_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.sqrt(np.nanmean((a - b) ** 2))))


@pytest.fixture(scope='module')
def pig_walk() -> Recording:
    return load_recording(PIG_WALK)


@pytest.fixture(scope='module')
def pig_static() -> Recording:
    return load_recording(PIG_STATIC)


@pytest.fixture(scope='module')
def pig_angles(pig_walk: Recording):
    return compute_knee_angles(pig_walk)


def _pair(tmp: Path, walk: Recording, static: Recording, name: str, **kw) -> tuple[Path, Path]:
    mv = write_trc(tmp / f'{name}_walk.trc', set_markers(walk, name, False, **kw), walk.rate_hz)
    st = write_trc(tmp / f'{name}_static.trc', set_markers(static, name, True, **kw),
                   static.rate_hz)
    return mv, st


# --------------------------------------------------------------------------- definitions
def test_builtin_sets_are_data_with_their_methods() -> None:
    sets = builtin_sets()
    assert {k: v.method for k, v in sets.items()} == {
        'plug_in_gait': 'pig', 'opensim_gait': 'midpoint', 'rajagopal': 'midpoint',
        'mocap_toolbox': 'three_point', 'cast': 'midpoint'}
    assert sets['opensim_gait'].labels('KNM', 'right') == ('R.Knee.Med',)
    assert sets['rajagopal'].cluster('thigh', 'left')[:3] == ('L.TH1', 'L.TH2', 'L.TH3')
    assert builtin_sets() is sets   # loaded once


@pytest.mark.parametrize('name', ['opensim_gait', 'rajagopal', 'cast', 'mocap_toolbox'])
def test_set_recognised_from_marker_names(tmp_path, pig_walk, name) -> None:
    mv = write_trc(tmp_path / 'w.trc', set_markers(pig_walk, name, False), 100.0)
    rec = load_recording(mv)
    assert rec.marker_set is not None and rec.marker_set.marker_set.name == name
    assert load_recording(PIG_WALK).marker_set.marker_set.name == 'plug_in_gait'


# --------------------------------------------------------------------------- each set
def test_rajagopal_set_with_static_is_plug_in_gait(tmp_path, pig_walk, pig_static,
                                                   pig_angles) -> None:
    """Lateral markers + clusters; medial landmarks and the hip centre from the static trial
    (CAST): the bundled walk's Plug-in Gait knee within 0.25 deg (measured 0.15 / 0.20)."""
    mv, st = _pair(tmp_path, pig_walk, pig_static, 'rajagopal')
    ka = compute_knee_angles(load_recording(mv), static=st)
    assert ka.method == 'midpoint' and ka.marker_set == 'rajagopal'
    assert ka.hip_point == {'left': 'LHJC', 'right': 'RHJC'}
    assert any('KNM rebuilt from the static trial' in n and 'CAST' in n for n in ka.notes)
    for side in ('left', 'right'):
        assert rmse_deg(ka.flexion_rad[side], pig_angles.flexion_rad[side]) < 0.25
        assert rmse_deg(ka.thigh_inclination_rad[side],
                        pig_angles.thigh_inclination_rad[side]) < 0.25
        # the KneeAngles fields the chain reads, for this set too
        hip = ka.hip_sagittal_m[side] - pig_angles.hip_sagittal_m[side]
        assert float(np.nanmax(np.abs(hip))) < 0.01
        assert ka.thigh_acc_rad_s2[side].shape == ka.time_s.shape
    np.testing.assert_allclose(ka.progression, pig_angles.progression, atol=1e-3)
    # the functional knee centre is not Plug-in Gait's (the chord function's) knee centre: on
    # this walk it sits 11-12 mm anterior and 7 mm distal of it, and flexion reads about 4 deg
    # more (measured +4.2 / +3.9 deg)
    fn = compute_knee_angles(load_recording(mv), static=st, knee_centre='functional')
    for side in ('left', 'right'):
        assert any(n.startswith(f'{side}: knee centre on the functional flexion axis')
                   for n in fn.notes)
        diff = np.degrees(fn.flexion_rad[side] - pig_angles.flexion_rad[side])
        assert 3.0 < float(np.nanmean(diff)) < 5.5 and float(np.nanstd(diff)) < 1.0


def _rot(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotations (n,3,3) about the unit ``axis`` by ``angle`` (n,) (Rodrigues)."""
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    a = np.asarray(angle)[:, None, None]
    return np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * (k @ k)


def test_functional_centre_of_a_hinge() -> None:
    """SARA on an exact hinge: the thigh cluster moves freely, the shank turns 0-65 deg about a
    thigh-fixed axis; the centre is the axis point nearest the prior, in every frame."""
    rng = np.random.default_rng(3)
    n = 200
    axis = np.array([0.95, 0.1, 0.2]) / np.linalg.norm([0.95, 0.1, 0.2])
    centre = np.array([0.1, 0.45, -0.05])
    thigh = {f'T{i}': centre + rng.normal(0, 0.08, 3) + [0, 0.2, 0] for i in range(4)}
    shank = {f'S{i}': centre + rng.normal(0, 0.08, 3) - [0, 0.2, 0] for i in range(4)}
    r1 = _rot(np.array([0.0, 1.0, 0.0]), np.linspace(0, 1.0, n)) @ _rot(
        np.array([1.0, 0.0, 0.0]), 0.3 * np.sin(np.linspace(0, 6, n)))
    t1 = np.stack([np.linspace(0, 1.5, n), 0.02 * np.sin(np.linspace(0, 9, n)), np.zeros(n)], 1)
    knee = np.radians(32.5 - 32.5 * np.cos(np.linspace(0, 4 * np.pi, n)))
    r2 = r1 @ _rot(axis, knee)
    # shank pose: x -> r1 (R_knee (x - c) + c) + t1
    t2 = t1 + np.einsum('nij,j->ni', r1, centre) - np.einsum('nij,j->ni', r2, centre)
    motion = {m: np.einsum('nij,j->ni', r1, p) + t1 for m, p in thigh.items()}
    motion.update({m: np.einsum('nij,j->ni', r2, p) + t2 for m, p in shank.items()})
    motion['T0'][5:9] = np.nan          # a gap in one thigh marker: three are enough
    prior = centre + 0.03 * axis + 0.01 * np.cross(axis, [0.0, 0.0, 1.0])
    got = functional_centre(cluster_poses(thigh, motion, n), cluster_poses(shank, motion, n),
                            prior)
    assert got is not None
    on_axis = centre + 0.03 * axis
    want = np.einsum('nij,j->ni', r1, on_axis) + t1
    np.testing.assert_allclose(got[0], want, atol=1e-9)
    assert 0.15 < got[1] < 0.3
    # a knee that hardly moves does not fix the axis
    still = {m: np.einsum('nij,j->ni', r1, p) + t1 for m, p in thigh.items()}
    r2s = r1 @ _rot(axis, np.radians(10 + 2 * np.sin(np.linspace(0, 9, n))))
    t2s = t1 + np.einsum('nij,j->ni', r1, centre) - np.einsum('nij,j->ni', r2s, centre)
    still.update({m: np.einsum('nij,j->ni', r2s, p) + t2s for m, p in shank.items()})
    assert functional_centre(cluster_poses(thigh, still, n), cluster_poses(shank, still, n),
                             prior) is None


def test_rajagopal_set_without_static_says_three_point(tmp_path, pig_walk, pig_angles) -> None:
    mv = write_trc(tmp_path / 'w.trc', set_markers(pig_walk, 'rajagopal', False), 100.0)
    ka = compute_knee_angles(load_recording(mv))
    assert ka.method == 'three_point'
    assert any(n.startswith('only a three-point estimate') and 'KNM' in n and '--static' in n
               for n in ka.notes)
    for side in ('left', 'right'):   # 7.6 / 5.1 deg, mostly the knee marker's offset
        assert rmse_deg(ka.flexion_rad[side], pig_angles.flexion_rad[side]) < 9.0


@pytest.mark.parametrize('name', ['opensim_gait', 'cast'])
def test_cluster_sets_with_static(tmp_path, pig_walk, pig_static, pig_angles, name) -> None:
    """Knee and ankle landmarks only in the static trial; no hip-centre landmark, so the
    Harrington hip: 1.6 / 1.5 deg from Plug-in Gait's Davis hip (measured)."""
    mv, st = _pair(tmp_path, pig_walk, pig_static, name)
    rec = load_recording(mv)
    with pytest.raises(MarkerError, match=r"landmark KNE \(lateral femoral epicondyle, left\).*"
                                          r"not in the file.*--static FILE"):
        compute_knee_angles(rec)
    ka = compute_knee_angles(rec, static=st)
    assert ka.method == 'midpoint' and set(ka.hip_point.values()) == {'hjc_harrington'}
    for side in ('left', 'right'):
        assert rmse_deg(ka.flexion_rad[side], pig_angles.flexion_rad[side]) < 2.0
        assert rmse_deg(ka.thigh_inclination_rad[side],
                        pig_angles.thigh_inclination_rad[side]) < 2.0


def test_mocap_toolbox_mat_structures(tmp_path, pig_walk, pig_angles) -> None:
    markers = set_markers(pig_walk, 'mocap_toolbox', False, leave_out=('HJC',))
    joints = {'Lhip': set_markers(pig_walk, 'mocap_toolbox', False)['Lhip'],
              'Rhip': set_markers(pig_walk, 'mocap_toolbox', False)['Rhip']}
    path = tmp_path / 'toolbox.mat'
    sio.savemat(path, {'walk1': toolbox_struct(markers, 100.0, 'walk1.c3d'),
                       'walk2': toolbox_struct({**markers, **joints}, 100.0, 'walk2.c3d')})
    with pytest.raises(FormatError, match=r"2 marker structures in the file \(walk1, walk2\):"
                                          r" pick one with --trial NAME"):
        load_recording(path)
    with pytest.raises(FormatError, match=r"no marker structure 'walk3'.*walk1, walk2"):
        load_recording(path, trial='walk3')
    rec = load_recording(path, trial='walk1')
    assert rec.rate_hz == 100.0 and rec.trial == 'walk1'
    assert rec.marker_set.marker_set.name == 'mocap_toolbox'
    ka = compute_knee_angles(rec)
    assert ka.method == 'three_point' and set(ka.hip_point.values()) == {'hjc_harrington'}
    for side in ('left', 'right'):
        assert rmse_deg(ka.flexion_rad[side], pig_angles.flexion_rad[side]) < 9.0
    # the joint-centre names of the toolbox (lhip): the hip centre itself
    ka2 = compute_knee_angles(load_recording(path, trial='walk2'))
    assert ka2.hip_point == {'left': 'LHIP', 'right': 'RHIP'}


def test_nexus_csv_without_subject_measurements(tmp_path, pig_walk, pig_angles) -> None:
    names = ['LASI', 'RASI', 'LPSI', 'RPSI', 'LTHI', 'LKNE', 'LTIB', 'LANK', 'LHEE', 'LTOE',
             'RTHI', 'RKNE', 'RTIB', 'RANK', 'RHEE', 'RTOE']
    path = write_nexus_csv(tmp_path / 'w.csv', {k: np.asarray(pig_walk.markers[k]) for k in names},
                           100.0)
    rec = load_recording(path)
    assert not rec.subject
    ka = compute_knee_angles(rec, 'three_point')      # needs no measurements
    assert set(ka.hip_point.values()) == {'hjc_harrington'}
    with pytest.raises(SubjectError, match=r'left.leg_length_m \(PROCESSING LLegLength\).*'
                                           r'--subject.*--method three_point'):
        compute_knee_angles(rec)
    subject = load_subject(config_dir() / 'subject_example.yaml')
    ka = compute_knee_angles(rec, subject=subject)
    assert ka.method == 'pig'
    for side in ('left', 'right'):
        assert rmse_deg(ka.flexion_rad[side], pig_angles.flexion_rad[side]) < 1e-3


# --------------------------------------------------------------------------- user sets
USER_SET = """marker_set:
  name: my_lab
  title: my lab's lower body
  method: midpoint
  landmarks:
    ASI: '{S}_FrontHip'
    PSI: '{S}_BackHip'
    KNE: {left: LeftKneeOut, right: RightKneeOut}
    KNM: {left: LeftKneeIn, right: RightKneeIn}
    ANK: '{S}_AnkleOut'
    ANM: '{S}_AnkleIn'
    HEE: '{S}_Heel'
    TOE: '{S}_Toe'
"""


def test_user_written_set(tmp_path, pig_walk, pig_static, pig_angles) -> None:
    spec = tmp_path / 'my_lab.yaml'
    spec.write_text(USER_SET)
    ms = load_marker_set(spec)
    assert ms.labels('KNE', 'left') == ('LeftKneeOut',) and ms.labels('ANK', 'right') == (
        'R_AnkleOut',)
    # a file in that set: the Rajagopal synthetic markers renamed
    raj = set_markers(pig_walk, 'rajagopal', True)
    rename = {'L.ASIS': 'L_FrontHip', 'R.ASIS': 'R_FrontHip', 'L.PSIS': 'L_BackHip',
              'R.PSIS': 'R_BackHip', 'L.Knee': 'LeftKneeOut', 'R.Knee': 'RightKneeOut',
              'L.MKnee': 'LeftKneeIn', 'R.MKnee': 'RightKneeIn', 'L.Ankle': 'L_AnkleOut',
              'R.Ankle': 'R_AnkleOut', 'L.MAnkle': 'L_AnkleIn', 'R.MAnkle': 'R_AnkleIn',
              'L.Heel': 'L_Heel', 'R.Heel': 'R_Heel', 'L.Toe': 'L_Toe', 'R.Toe': 'R_Toe'}
    path = write_trc(tmp_path / 'lab.trc', {v: raj[k] for k, v in rename.items()}, 100.0)
    rec = load_recording(path, marker_set=spec)
    ka = compute_knee_angles(rec)
    assert ka.marker_set == 'my_lab' and ka.method == 'midpoint'
    for side in ('left', 'right'):   # Harrington hip: as the cluster sets
        assert rmse_deg(ka.flexion_rad[side], pig_angles.flexion_rad[side]) < 2.0
    # a file lacking one of its markers: the error names the landmark and the marker
    del rename['R.MKnee']
    path = write_trc(tmp_path / 'lab2.trc', {v: raj[k] for k, v in rename.items()}, 100.0)
    rec = load_recording(path, marker_set=spec)
    with pytest.raises(MarkerError, match=r"marker 'RightKneeIn': landmark KNM \(medial femoral"
                                          r" epicondyle, right\) of marker set 'my_lab'"):
        compute_knee_angles(rec, 'midpoint', sides=('right',))
    est = compute_knee_angles(rec, sides=('right',))     # auto: the estimate, and it says why
    assert est.method == 'three_point' and 'landmark KNM' in est.notes[1]


@pytest.mark.parametrize('edit, message', [
    (("    ANM: '{S}_AnkleIn'\n", ''), r"method midpoint\) has no landmark ANM \(medial malleolus\)"),
    (('KNM:', 'KNEE_MEDIAL:'), r"unknown landmark 'marker_set.landmarks.KNEE_MEDIAL'"),
    (('method: midpoint', 'method: fancy'), r"'marker_set.method' must be one of"),
    (("    ASI: '{S}_FrontHip'\n", ''), r'has no hip point'),
])
def test_user_set_checked_with_one_line(tmp_path, edit, message) -> None:
    spec = tmp_path / 'bad.yaml'
    spec.write_text(USER_SET.replace(*edit))
    with pytest.raises(ConfigError, match=message) as exc:
        load_marker_set(spec)
    assert '\n' not in str(exc.value) and str(spec) in str(exc.value)


def test_example_set_file_loads() -> None:
    ms = load_marker_set(config_dir() / 'marker_set_example.yaml')
    assert ms.method in ('pig', 'midpoint', 'three_point')
    assert recognise([lab for per in ms.landmarks.values() for labs in per.values()
                      for lab in labs], ms).n_matched > 10


# --------------------------------------------------------------------------- OpenSim
def _ik_reference() -> dict[str, np.ndarray]:
    with open(IK_REFERENCE, encoding='utf-8') as fh:
        rows = list(csv.DictReader(fh))
    return {'time': np.array([float(r['time_s']) for r in rows]),
            'right': np.radians([float(r['knee_angle_r_deg']) for r in rows]),
            'left': np.radians([float(r['knee_angle_l_deg']) for r in rows])}


def test_rajagopal_walk_against_opensim_ik() -> None:
    """The real Stanford-set walk with its static trial against OpenSim 4.6's Scale + IK
    knee_angle (reference/make_reference_ik.py).  With the knee centre on the walk's functional
    flexion axis (SARA): left 1.74, right 1.47 deg RMSE.  With the epicondyle midpoint (CAST):
    right 1.67, left 7.9 deg, a -7.3 deg offset: the static trial's left thigh cluster -> knee
    relation is not the walk's (docs/mocap.md, "OpenSim")."""
    ref = _ik_reference()
    rec = load_recording(RAJ_WALK)
    fn = compute_knee_angles(rec, static=RAJ_STATIC, knee_centre='functional')
    assert fn.marker_set == 'rajagopal' and fn.method == 'midpoint'
    np.testing.assert_allclose(fn.time_s, ref['time'], atol=1e-9)
    for side in ('left', 'right'):
        assert rmse_deg(fn.flexion_rad[side], ref[side]) < 2.0
        assert any(n.startswith(f'{side}: knee centre on the functional flexion axis')
                   for n in fn.notes)
    ka = compute_knee_angles(rec, static=RAJ_STATIC)
    assert ka.marker_set == 'rajagopal' and ka.method == 'midpoint'
    assert rmse_deg(ka.flexion_rad['right'], ref['right']) < 2.0
    err_left = np.degrees(ka.flexion_rad['left'] - ref['left'])
    assert float(np.sqrt(np.mean(err_left ** 2))) < 9.0
    assert -8.5 < float(np.mean(err_left)) < -6.0 and float(np.std(err_left)) < 3.5
    # the cause: the cluster -> knee relation of the static differs from the walk's on the left
    st = load_recording(RAJ_STATIC)
    gap_mm = {}
    for s in ('L', 'R'):
        th = [m for m in (f'{s}.TH{i}' for i in range(1, 5)) if m in rec.markers]
        pos = static_positions(st.markers, th + [s + 'KNE'])
        knee = rebuild({m: pos[m] for m in th}, {s + 'KNE': pos[s + 'KNE']}, rec.markers,
                       rec.n_frames)[s + 'KNE']
        gap_mm[s] = 1000 * float(np.mean(np.linalg.norm(knee - rec.markers[s + 'KNE'], axis=1)))
        # the cluster itself is rigid across the trials (its distances agree within 1 mm) but
        # every thigh marker is closer to the lateral knee marker in the walk, on the left even
        # with the knee straight (OpenSim flexion < 10 deg: 8-16 mm; right 1-2 mm)
        straight = ref['left' if s == 'L' else 'right'] < np.radians(10.0)
        for i, a in enumerate(th):
            for b in th[i + 1:]:
                d_st = np.linalg.norm(pos[a] - pos[b])
                d_mv = np.nanmedian(np.linalg.norm(rec.markers[a] - rec.markers[b], axis=1))
                assert abs(d_mv - d_st) < 0.0015
            d_st = np.linalg.norm(pos[a] - pos[s + 'KNE'])
            d_mv = np.nanmedian(np.linalg.norm(rec.markers[a] - rec.markers[s + 'KNE'],
                                               axis=1)[straight])
            assert (d_st - d_mv > 0.008) if s == 'L' else (abs(d_st - d_mv) < 0.0025)
    assert gap_mm['L'] > 20.0 and gap_mm['R'] < 15.0
    # without the static trial: the three-point estimate, and it says so
    est = compute_knee_angles(rec)
    assert est.method == 'three_point' and est.notes[1].startswith('only a three-point')
    for side in ('left', 'right'):
        assert rmse_deg(est.flexion_rad[side], ref[side]) < 6.0
    with pytest.raises(ValueError, match="knee_centre 'hinge' not one of"):
        compute_knee_angles(rec, knee_centre='hinge')


# --------------------------------------------------------------------------- command line
def test_knee_angles_prints_set_and_method(tmp_path) -> None:
    out = subprocess.run([str(KNEE), 'angles', str(RAJ_WALK), '--static', str(RAJ_STATIC),
                          '--out', str(tmp_path / 'a')], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert 'marker set rajagopal, method midpoint, sides left, right' in out.stdout
    assert 'rebuilt from the static trial static_walk_1.trc' in out.stdout
    out = subprocess.run([str(KNEE), 'angles', str(RAJ_WALK), '--out', str(tmp_path / 'b')],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and 'method three_point' in out.stdout
    assert 'only a three-point estimate' in out.stdout


def test_knee_angles_toolbox_trial_and_refusals(tmp_path, pig_walk) -> None:
    markers = set_markers(pig_walk, 'mocap_toolbox', False, leave_out=('HJC',))
    path = tmp_path / 't.mat'
    sio.savemat(path, {'a': toolbox_struct(markers, 100.0, 'a'),
                       'b': toolbox_struct(markers, 100.0, 'b')})
    out = subprocess.run([str(KNEE), 'angles', str(path), '--out', str(tmp_path / 'x')],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and '(a, b): pick one with --trial NAME' in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1
    out = subprocess.run([str(KNEE), 'angles', str(path), '--trial', 'b', '--out',
                          str(tmp_path / 'y')], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert 't.mat (structure b): mat' in out.stdout and 'marker set mocap_toolbox' in out.stdout


def test_mocap_node_streams_another_set() -> None:
    """knee launch's mocap node reads the set too (method auto): the Rajagopal walk without a
    static trial gives the three-point estimate, as compute_knee_angles does."""
    from knee_mocap.mocap_node import build_streams

    streams = build_streams(RAJ_WALK, imu_source='none')
    ka = compute_knee_angles(load_recording(RAJ_WALK))
    assert streams.vicon is not None and ka.method == 'three_point'
    col = streams.vicon.names.index('right_knee_flexion')
    np.testing.assert_allclose(streams.vicon.position[:, col], ka.flexion_rad['right'],
                               atol=1e-12)
    assert len(streams.events) == 8
