"""`knee angles` through the installed console command (.venv/bin/knee) in a subprocess."""
from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from knee_mocap.recording import load_recording

from conftest import DATA, PIG_WALK, STAIRS_C3D, STAIRS_CSV

KNEE = Path(sys.executable).parent / 'knee'


def _knee(*args: str) -> subprocess.CompletedProcess:
    assert KNEE.is_file(), f'{KNEE} missing (README set-up)'
    return subprocess.run([str(KNEE), 'angles', *args], capture_output=True, text=True,
                          timeout=120)


def _read(path: Path) -> list[dict[str, str]]:
    with open(path, newline='') as fh:
        return list(csv.DictReader(fh))


def test_help() -> None:
    res = _knee('--help')
    assert res.returncode == 0
    for opt in ('--out', '--method', '--subject', '--format'):
        assert opt in res.stdout


def test_walk_pig_outputs(tmp_path: Path) -> None:
    out = tmp_path / 'walk'
    res = _knee(str(PIG_WALK), '--out', str(out))
    assert res.returncode == 0, res.stderr
    rows = _read(out / 'angles.csv')
    assert list(rows[0]) == ['time_s', 'left_knee_flexion_deg', 'left_thigh_inclination_deg',
                             'right_knee_flexion_deg', 'right_thigh_inclination_deg']
    assert len(rows) == 293
    rec = load_recording(PIG_WALK)
    for side, label in (('left', 'LKneeAnglesV'), ('right', 'RKneeAnglesV')):
        ours = np.array([float(r[f'{side}_knee_flexion_deg']) for r in rows])
        assert np.sqrt(np.mean((ours - rec.model_outputs[label][:, 0]) ** 2)) < 1.0
    events = _read(out / 'events.csv')
    assert list(events[0]) == ['side', 'event', 'time_s', 'source']
    assert len(events) == 12  # the file's events (default --events auto)
    assert {e['source'] for e in events} == {'file'}
    assert {e['event'] for e in events} == {'heel_strike', 'toe_off'}
    png = (out / 'knee_angle_cycle.png').read_bytes()
    assert png[:8] == b'\x89PNG\r\n\x1a\n' and len(png) > 10_000
    assert 'full cycles' in res.stdout


def test_three_point_and_marker_events(tmp_path: Path) -> None:
    out = tmp_path / 'tp'
    res = _knee(str(STAIRS_C3D), '--out', str(out), '--method', 'three_point',
                '--events', 'markers', '--format', 'c3d')
    assert res.returncode == 0, res.stderr
    events = _read(out / 'events.csv')
    assert len(events) >= 6
    times = [float(e['time_s']) for e in events]
    assert times == sorted(times)
    assert {e['source'] for e in events} == {'markers'}


def test_refuses_non_empty_out(tmp_path: Path) -> None:
    out = tmp_path / 'busy'
    out.mkdir()
    (out / 'keep.txt').write_text('mine')
    res = _knee(str(PIG_WALK), '--out', str(out))
    assert res.returncode == 2
    assert 'not empty' in res.stderr and str(out) in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1 and 'Traceback' not in res.stderr
    assert (out / 'keep.txt').read_text() == 'mine'


@pytest.mark.parametrize('make,needle', [
    (lambda d: d / 'missing.c3d', 'missing.c3d'),
    (lambda d: (d / 'e.c3d').write_bytes(b'') or d / 'e.c3d', 'e.c3d: file is empty'),
    (lambda d: STAIRS_CSV, 'no marker trajectories'),
])
def test_bad_input_one_line_error(tmp_path: Path, make, needle: str) -> None:
    res = _knee(str(make(tmp_path)), '--out', str(tmp_path / 'o'))
    assert res.returncode == 2
    assert needle in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    assert not (tmp_path / 'o').exists()  # nothing written on bad input


def test_subject_yaml_error_names_field(tmp_path: Path) -> None:
    bad = tmp_path / 'subj.yaml'
    bad.write_text('left: {leg_length_m: 0.92, knee_width_m: 2.0, ankle_width_m: 0.07}\n'
                   'right: {leg_length_m: 0.92, knee_width_m: 0.1, ankle_width_m: 0.07}\n')
    res = _knee(str(PIG_WALK), '--out', str(tmp_path / 'o'), '--subject', str(bad))
    assert res.returncode == 2
    assert "field 'left.knee_width_m'" in res.stderr


def test_accelerometer_log_input(tmp_path: Path) -> None:
    # virtual ADXL335 sensors computed from the Vicon walk (knee_mocap.virtual_imu), written as
    # a counts log: `knee angles` detects the log from its content and uses the thigh/shank pair
    from knee_mocap.accel import write_accelerometer_log
    from knee_mocap.virtual_imu import virtual_accelerometer_log

    rec = load_recording(PIG_WALK)
    log = virtual_accelerometer_log(rec, sides=('left', 'right'))
    path = write_accelerometer_log(tmp_path / 'acc.txt', log.time_s, log.counts, unit='counts',
                                   rate_hz=log.rate_hz, params=log.params)
    out = tmp_path / 'acc_out'
    res = _knee(str(path), '--out', str(out))
    assert res.returncode == 0, res.stderr
    rows = _read(out / 'angles.csv')
    assert 'left_knee_flexion_deg' in rows[0] and 'right_thigh_inclination_deg' in rows[0]
    flex = np.array([float(r['left_knee_flexion_deg']) for r in rows])
    # gravity-only inclinations swing with the walk: the knee range spans tens of degrees
    assert np.ptp(flex) > 30
    assert _read(out / 'events.csv') == []


def test_long_gap_frames_left_out(tmp_path: Path) -> None:
    from knee_mocap.readers.trc import write_trc

    rec = load_recording(PIG_WALK)
    markers = {k: rec.markers[k].copy() for k in ('LASI', 'RASI', 'LPSI', 'RPSI', 'LTHI', 'LKNE',
                                                  'LTIB', 'LANK', 'RTHI', 'RKNE', 'RTIB', 'RANK')}
    markers['LKNE'][100:130] = np.nan  # 0.3 s: longer than max_gap_s = 0.1 s
    src = write_trc(tmp_path / 'gap.trc', markers, rec.rate_hz, first_frame=rec.first_frame)
    out = tmp_path / 'o'
    res = _knee(str(src), '--out', str(out), '--subject',
                str(Path(__file__).resolve().parents[1] / 'config' / 'subject_example.yaml'))
    assert res.returncode == 0, res.stderr
    assert 'gap LKNE: frames 825-854' in res.stdout  # first_frame 725 + 100 .. + 129
    rows = _read(out / 'angles.csv')
    assert len(rows) == 293  # the right side is still valid in those frames
    left = [r['left_knee_flexion_deg'] for r in rows]
    assert all(v == '' for v in left[100:130])
    assert all(v != '' for v in left[:100] + left[130:])
    assert all(r['right_knee_flexion_deg'] != '' for r in rows)


def test_functional_knee_centre_against_opensim(tmp_path: Path) -> None:
    """``--knee-centre functional`` on the Rajagopal walk with its static trial: both knees
    within 2 deg RMSE of OpenSim 4.6's IK knee_angle (the epicondyle midpoint gives 7.9 deg on
    the left; knee_mocap/test/test_marker_sets.py has the cause)."""
    raj = DATA / 'opensim-rajagopal-walk'
    out = tmp_path / 'functional'
    res = _knee(str(raj / 'ExpData' / 'motion_capture_walk.trc'), '--static',
                str(raj / 'ExpData' / 'static_walk_1.trc'), '--knee-centre', 'functional',
                '--out', str(out))
    assert res.returncode == 0, res.stderr
    assert 'functional flexion axis' in res.stdout
    rows = _read(out / 'angles.csv')
    ref = _read(raj / 'reference' / 'ik_knee_angle.csv')
    assert len(rows) == len(ref)
    for side, col in (('left', 'knee_angle_l_deg'), ('right', 'knee_angle_r_deg')):
        ours = np.array([float(r[f'{side}_knee_flexion_deg']) for r in rows])
        theirs = np.array([float(r[col]) for r in ref])
        assert np.sqrt(np.mean((ours - theirs) ** 2)) < 2.0


def test_cycle_plot_legend_names_what_it_draws(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The cycle figure's legend: '± SD' only where two or more cycles are averaged, one cycle
    drawn as such, and the toe-off lines named."""
    import knee_mocap.angles_cli as cli
    from knee_mocap.angles import compute_knee_angles
    from knee_mocap.events import full_cycles

    figures: list = []
    monkeypatch.setattr(cli, 'save_cycle_figure', lambda fig, *a: figures.append(fig))
    rec = load_recording(PIG_WALK)
    ka = compute_knee_angles(rec)
    events = list(rec.events)
    counts = cli.plot_cycles(tmp_path / 'c.png', ka, events, 'walk')
    assert counts == {'left': 2, 'right': 2}
    # keep the first full left cycle only: its strikes and the toe off between them
    (t0, t1), _ = full_cycles(events, 'left')
    one = [e for e in events if e.side == 'right' or t0 - 1e-9 <= e.t <= t1 + 1e-9]
    assert cli.plot_cycles(tmp_path / 'd.png', ka, one, 'walk')['left'] == 1
    two, single = ([t.get_text() for t in ax.get_legend().get_texts()] for ax in
                   (figures[0].axes[0], figures[1].axes[0]))
    assert two == ['± SD', 'mean of 2 cycles', 'toe off']
    assert single == ['1 cycle', 'toe off']
