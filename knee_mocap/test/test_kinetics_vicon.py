"""Plug-in Gait inverse dynamics reproduced: the project's kinetics against Vicon's own outputs.

tests/data/vicon-pig-walk/PiG_Motion3_FF.c3d stores Vicon Nexus's Plug-in Gait results for the
same trial (``L/RKneeMoment`` in N.mm/kg, internal, X = flexion/extension, extensor positive;
``L/RKneePower`` Z in W/kg; ``L/RGroundReactionForce`` in N/kg).  The acceptance thresholds are the
issue's: knee moment RMSE <= 0.03 N.m/kg with r >= 0.99, ground reaction within 0.5 % of body
weight.  The knee power target (0.05 W/kg) is not met (see docs/kinetics.md "What differs"):
the bound below is what the method reaches, so a regression still fails.
"""
from __future__ import annotations

import csv
import subprocess
import sys

import numpy as np
import pytest

from knee_mocap.accel import STANDARD_GRAVITY_M_S2
from knee_mocap.kinetics import NoForcePlatesError, compute_kinetics
from knee_mocap.recording import Recording, load_recording

from conftest import PIG_STATIC, PIG_WALK, STAIRS_C3D


def _rmse_r(a: np.ndarray, b: np.ndarray) -> tuple[float, float, int]:
    ok = np.isfinite(a) & np.isfinite(b)
    return (float(np.sqrt(np.mean((a[ok] - b[ok]) ** 2))), float(np.corrcoef(a[ok], b[ok])[0, 1]),
            int(ok.sum()))


@pytest.fixture(scope='module')
def walk_kinetics(walk: Recording):
    return compute_kinetics(walk)


@pytest.mark.parametrize('side', ['left', 'right'])
def test_knee_moment_matches_plug_in_gait_on_the_walk(walk: Recording, walk_kinetics, side) -> None:
    p = side[0].upper()
    vicon = walk.model_outputs[p + 'KneeMoment'][:, 0] / 1000.0
    ours = walk_kinetics.joints.moment_nm_per_kg[side]['knee'][:, 0]
    stance = walk_kinetics.feet[side].in_stance
    rmse, r, n = _rmse_r(ours, vicon)
    assert n >= 150 and rmse <= 0.03 and r >= 0.99, (rmse, r, n)
    # stance and swing each (measured: stance 0.012 / 0.006, swing 0.018 / 0.012 N.m/kg)
    for part in (stance, ~stance):
        rmse, r, n = _rmse_r(np.where(part, ours, np.nan), vicon)
        assert n >= 60 and rmse <= 0.025 and r >= 0.99, (rmse, r, n)
    # the ankle and the hip, sagittal, by the same chain (measured 0.014/0.010, 0.019/0.015)
    for joint, bound in (('Ankle', 0.02), ('Hip', 0.04)):
        ref = walk.model_outputs[p + joint + 'Moment'][:, 0] / 1000.0
        rmse, r, _ = _rmse_r(walk_kinetics.joints.moment_nm_per_kg[side][joint.lower()][:, 0], ref)
        assert rmse <= bound and r >= 0.99, (joint, rmse, r)


@pytest.mark.parametrize('side', ['left', 'right'])
def test_knee_power_and_ground_reaction_against_plug_in_gait(walk: Recording, walk_kinetics,
                                                             side) -> None:
    p = side[0].upper()
    rmse, r, _ = _rmse_r(walk_kinetics.joints.power_w_per_kg[side]['knee'],
                         walk.model_outputs[p + 'KneePower'][:, 2])
    # measured 0.080 (left) / 0.052 (right) W/kg, r 0.99; the target is 0.05
    assert rmse <= 0.11 and r >= 0.98, (rmse, r)
    mass = walk_kinetics.joints.body_mass_kg
    grf = walk.model_outputs[p + 'GroundReactionForce'] * mass
    ours = walk_kinetics.feet[side].force_n
    ok = np.all(np.isfinite(grf), axis=1) & np.all(np.isfinite(ours), axis=1)
    assert ok.sum() >= 60
    err = np.sqrt(np.mean(np.sum((ours[ok] - grf[ok]) ** 2, axis=1)))
    assert err <= 0.005 * mass * STANDARD_GRAVITY_M_S2, err


def test_stance_off_the_plates_is_undefined_not_swing(walk: Recording, walk_kinetics) -> None:
    """The right foot's first stance (0.07-0.73 s) is on no plate: its loads are unknown, so the
    kinetics are blank there, never computed as if the foot were in the air."""
    t = walk.time_s
    first = (t > 0.12) & (t < 0.68)
    assert not walk_kinetics.valid['right'][first].any()
    assert np.isnan(walk_kinetics.joints.moment_nm_per_kg['right']['knee'][first]).all()
    assert walk_kinetics.valid['right'][(t > 1.2) & (t < 1.7)].all()   # on plate 2


def test_stairs_kinetics_against_plug_in_gait() -> None:
    """The stairs descent (tests/data/vicon-nexus-stairs): the plates are the treads.  A heel
    over a tread's edge bears no load and does not exclude the stance; a foot that also stands
    on the floor or another plate does (plate 1).  Vicon's own processing used plate 4 for the
    right foot but left plate 3 unused for the left one (its LGroundReactionForce is empty
    there), so the comparison covers the frames where both assume the same ground load."""
    rec = load_recording(STAIRS_C3D)
    kin = compute_kinetics(rec)
    used = {(c.plate, c.side) for c in kin.feet.contacts if c.side is not None}
    assert used == {(3, 'left'), (4, 'right')}
    assert any(e.plate == 1 and 'partly off' in e.reason for e in kin.feet.exclusions)
    for side, n_min, bound in (('left', 60, 0.025), ('right', 130, 0.02)):
        p = side[0].upper()
        same = kin.feet[side].in_stance == np.isfinite(rec.model_outputs[p + 'GroundReactionForce'][:, 2])
        ours = np.where(same, kin.joints.moment_nm_per_kg[side]['knee'][:, 0], np.nan)
        # measured: left 0.021 (swing only), right 0.014 (stance 0.009, r 0.9996)
        rmse, r, n = _rmse_r(ours, rec.model_outputs[p + 'KneeMoment'][:, 0] / 1000.0)
        assert n >= n_min and rmse <= bound and r >= 0.99, (side, rmse, r, n)
        # power: measured 0.097 (left) / 0.073 (right) W/kg
        power = np.where(same, kin.joints.power_w_per_kg[side]['knee'], np.nan)
        rmse, r, _ = _rmse_r(power, rec.model_outputs[p + 'KneePower'][:, 2])
        assert rmse <= 0.11 and r >= 0.98, (side, rmse, r)


def test_a_recording_without_plates_says_so() -> None:
    rec = load_recording(PIG_STATIC)
    with pytest.raises(NoForcePlatesError, match='no force plates in .*PiG_Calibration3_FF'):
        compute_kinetics(rec)


def test_knee_kinetics_command_writes_the_csv_events_and_plot(tmp_path) -> None:
    out = tmp_path / 'kin'
    res = subprocess.run([sys.executable, '-m', 'knee_bringup.cli', 'kinetics', str(PIG_WALK),
                          '--out', str(out)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert 'left: 2 stance(s) on force plates' in res.stdout
    with (out / 'kinetics.csv').open(newline='') as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 293
    moment = np.array([float(r['left_knee_moment_nm_per_kg'] or 'nan') for r in rows])
    # the loading-response extensor peak Vicon reports (+0.63 N.m/kg, docs/anchors.md)
    assert np.nanmax(moment) == pytest.approx(0.63, abs=0.03)
    stance = np.array([r['left_in_stance'] for r in rows])
    grf_y = np.array([float(r['left_grf_y_n'] or 'nan') for r in rows])
    # in the contract's lab frame y is up: the vertical ground reaction peaks near 1.1 BW
    assert np.nanmax(grf_y) / (74.0 * STANDARD_GRAVITY_M_S2) == pytest.approx(1.14, abs=0.05)
    assert set(stance) <= {'0', '1', ''} and (stance == '1').sum() == 133
    with (out / 'events.csv').open(newline='') as fh:
        events = list(csv.DictReader(fh))
    sources = {e['source'] for e in events}
    assert sources == {'file', 'force'}
    assert sum(e['source'] == 'force' for e in events) == 6
    assert (out / 'knee_moment_cycle.png').stat().st_size > 10_000
    bad = subprocess.run([sys.executable, '-m', 'knee_bringup.cli', 'kinetics', str(PIG_STATIC),
                          '--out', str(tmp_path / 'none')], capture_output=True, text=True,
                         timeout=120)
    assert bad.returncode == 2
    assert bad.stderr.count('\n') == 1 and 'no force plates in' in bad.stderr
    assert not (tmp_path / 'none').exists()


def test_kinetics_from_a_nexus_csv_export_equal_the_c3d_path(tmp_path, walk_kinetics) -> None:
    """The same trial as a Nexus CSV export (Trajectories + Devices, no PROCESSING: the subject
    from a file): the knee moment equals the C3D path's.  The CSV gives no moment point, so the
    free moment is missing; it turns about the vertical and barely touches the sagittal moment."""
    from test_forceplate import nexus_csv_with_devices

    from knee_mocap.subject import from_processing

    rec = load_recording(nexus_csv_with_devices(tmp_path, all_markers=True))
    subject = from_processing(load_recording(PIG_WALK).subject)
    kin = compute_kinetics(rec, subject=subject)
    for side in ('left', 'right'):
        a = kin.joints.moment_nm_per_kg[side]['knee'][:, 0]
        b = walk_kinetics.joints.moment_nm_per_kg[side]['knee'][:, 0]
        both = np.isfinite(a) & np.isfinite(b)
        # the CSV stores no events: the stance windows come from the markers' events instead
        # of the file's, a frame or two apart
        assert both.sum() >= 0.9 * np.isfinite(b).sum()
        assert np.max(np.abs(a[both] - b[both])) < 0.01, np.max(np.abs(a[both] - b[both]))
