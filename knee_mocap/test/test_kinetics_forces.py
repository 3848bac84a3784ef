"""Kinetics with the markers and the forces in two files (``knee kinetics FILE --forces FORCES``).

Known answer: the Vicon walk's markers written as a TRC and its own three plates as an OpenSim
external-loads .mot (both turned into OpenSim's y-up lab) give the knee moment the C3D gives;
the time bases must agree (one-line errors naming the force file and field); the Rajagopal
walk's TRC + grf_walk.mot give per-foot vertical GRF peaks of a normal walk (1.0-1.3 body
weight; Winter 2009, ch. 5).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from knee_mocap.angles import resolve_subject
from knee_mocap.errors import FormatError
from knee_mocap.forceplate import assign_feet, check_time_base, load_ground_reactions
from knee_mocap.kinetics import compute_kinetics
from knee_mocap.kinetics_cli import main as kinetics_main
from knee_mocap.readers.trc import write_trc
from knee_mocap.recording import Recording, load_recording

from conftest import DATA, PIG_WALK

G = 9.80665
RAJAGOPAL = DATA / 'opensim-rajagopal-walk' / 'ExpData'
#: the Rajagopal subject's mass (Scale/scale_setup_walk_scaleOnly.xml, <mass>)
RAJAGOPAL_MASS_KG = 85.0668
#: z-up Vicon lab -> OpenSim's ground (x forward, y up, z right): (x, y, z) -> (x, z, -y)
TO_OPENSIM = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
#: the knee moment from the two files against the C3D's (N.m/kg), over the frames both give
#: (measured: RMSE 6.5e-4 left / 1.4e-4 right, max 0.0077 / 0.0017, at a contact's first or last
#: frame: the .mot has no moment where a plate is unloaded, so the centred window there differs
#: slightly, as with the Nexus CSV; the vertical GRF agrees to 2e-9 N)
KNEE_MOMENT_RMSE_NM_PER_KG = 0.002
KNEE_MOMENT_MAX_NM_PER_KG = 0.015


def write_mot(path: Path, time_s: np.ndarray, groups: dict[str, tuple[np.ndarray, ...]]) -> Path:
    """An OpenSim external-loads file: per group prefix ``<p>``, ``<p>ground_force_v*`` (N),
    ``<p>ground_force_p*`` (m) and ``<p>ground_torque_*`` (N.m), each (n, 3)."""
    cols = ['time']
    data = [time_s[:, None]]
    for prefix, (force, point, torque) in groups.items():
        cols += [f'{prefix}ground_force_v{c}' for c in 'xyz']
        cols += [f'{prefix}ground_force_p{c}' for c in 'xyz']
        cols += [f'{prefix}ground_torque_{c}' for c in 'xyz']
        data += [force, point, torque]
    table = np.nan_to_num(np.hstack(data))
    lines = [path.stem, 'version=1', f'nRows={table.shape[0]}', f'nColumns={len(cols)}',
             'inDegrees=no', 'endheader', '\t'.join(cols)]
    lines += ['\t'.join(f'{v:.8f}' for v in row) for row in table]
    path.write_text('\n'.join(lines) + '\n', encoding='utf-8')
    return path


def walk_as_two_files(tmp_path: Path, walk: Recording, time_shift_s: float = 0.0,
                      rate_step: int = 1) -> tuple[Path, Path]:
    """The walk's markers as a TRC and its plates (1 kHz, no side: plates ``1_``..``3_``) as a
    .mot, both in OpenSim's y-up lab; ``time_shift_s`` / ``rate_step`` spoil the force clock."""
    trc = write_trc(tmp_path / 'walk.trc', {m: walk.markers[m] @ TO_OPENSIM.T
                                            for m in walk.markers}, walk.rate_hz,
                    first_frame=walk.first_frame)
    grf = load_ground_reactions(walk)
    n = grf.plates[0].n_samples
    t = walk.start_time_s + np.arange(n) / grf.rate_hz + time_shift_s
    groups = {f'{p.number}_': (p.force_n @ TO_OPENSIM.T, p.cop_m @ TO_OPENSIM.T,
                               p.free_moment_nm @ TO_OPENSIM.T) for p in grf.plates}
    sl = slice(None, None, rate_step)
    mot = write_mot(tmp_path / 'walk_grf.mot', t[sl],
                    {k: tuple(a[sl] for a in v) for k, v in groups.items()})
    return trc, mot


def test_forces_file_gives_the_c3d_knee_moment(tmp_path: Path, walk: Recording) -> None:
    trc, mot = walk_as_two_files(tmp_path, walk)
    markers = load_recording(trc)
    assert markers.up_axis == 1 and markers.start_time_s == pytest.approx(walk.start_time_s)
    ref = compute_kinetics(walk)
    two = compute_kinetics(markers, subject=resolve_subject(walk, None), forces=mot)
    assert [(c.plate, c.side) for c in two.feet.contacts] == [(1, 'left'), (2, 'right'),
                                                             (3, 'left')]
    for side in ('left', 'right'):
        both = ref.valid[side] & two.valid[side]
        assert both.sum() >= 0.9 * ref.valid[side].sum()
        a = two.joints.moment_nm_per_kg[side]['knee'][both, 0]
        b = ref.joints.moment_nm_per_kg[side]['knee'][both, 0]
        err = a - b
        assert np.sqrt(np.mean(err ** 2)) < 0.005, side
        assert np.max(np.abs(err)) < KNEE_MOMENT_MAX_NM_PER_KG, side
        # the vertical GRF in the same frames: OpenSim's y is the C3D's z
        st = both & two.feet[side].in_stance & ref.feet[side].in_stance
        np.testing.assert_allclose(two.feet[side].force_n[st, 1], ref.feet[side].force_n[st, 2],
                                   atol=1e-6)


def test_forces_file_on_the_command_line(tmp_path: Path, walk: Recording,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    trc, mot = walk_as_two_files(tmp_path, walk)
    subject = tmp_path / 'subject.yaml'
    import yaml
    subject.write_text(yaml.safe_dump(resolve_subject(walk, None).to_yaml_dict()),
                       encoding='utf-8')
    out = tmp_path / 'out'
    assert kinetics_main([str(trc), '--forces', str(mot), '--subject', str(subject),
                          '--out', str(out)]) == 0
    text = capsys.readouterr().out
    assert 'ground reactions from walk_grf.mot' in text
    rows = (out / 'kinetics.csv').read_text().splitlines()
    assert len(rows) == walk.n_frames + 1 and 'left_knee_moment_nm_per_kg' in rows[0]
    assert 'force' in (out / 'events.csv').read_text()


@pytest.mark.parametrize('shift,step,field,words', [
    (0.05, 1, 'time', 'start together'),
    (0.0, 4, 'time', 'not an integer multiple'),
])
def test_force_clock_must_match(tmp_path: Path, walk: Recording, shift: float, step: int,
                                field: str, words: str) -> None:
    """A force file starting 50 ms late, or at 250 Hz for 100 Hz markers: one line naming it."""
    trc, mot = walk_as_two_files(tmp_path, walk, time_shift_s=shift, rate_step=step)
    if step == 4:  # 250 Hz: 2.5 samples per marker frame
        text = mot.read_text().splitlines()
        rows = [r.split('\t') for r in text[7:]]
        t0 = float(rows[0][0])
        rows = [[f'{t0 + k / 250.0:.8f}'] + r[1:] for k, r in enumerate(rows)]
        mot.write_text('\n'.join(text[:7] + ['\t'.join(r) for r in rows]) + '\n')
    markers = load_recording(trc)
    with pytest.raises(FormatError, match=words) as err:
        compute_kinetics(markers, subject=resolve_subject(walk, None), forces=mot)
    msg = str(err.value)
    assert msg.startswith(str(mot)) and f"field '{field}'" in msg and '\n' not in msg


def test_force_file_in_another_lab_frame(tmp_path: Path, walk: Recording) -> None:
    """C3D markers (z up) with a .mot (OpenSim: y up): refused, naming the .mot."""
    _, mot = walk_as_two_files(tmp_path, walk)
    with pytest.raises(FormatError, match='one lab frame') as err:
        compute_kinetics(walk, forces=mot)
    assert str(err.value).startswith(str(mot)) and "field 'up axis'" in str(err.value)


def test_rajagopal_walk_grf_peaks() -> None:
    """OpenSim's Rajagopal walk: TRC markers + grf_walk.mot (2 kHz, one load per foot, named
    by side): the clocks agree, two right and one left stance, and each foot's vertical GRF
    peaks at 1.0-1.3 body weights (measured 1.12 left, 1.13 right)."""
    rec = load_recording(RAJAGOPAL / 'motion_capture_walk.trc')
    grf = load_ground_reactions(RAJAGOPAL / 'grf_walk.mot')
    check_time_base(rec, grf)
    assert grf.source == 'opensim_mot' and grf.rate_hz == pytest.approx(2000.0)
    feet = assign_feet(rec, grf, method='centred')
    assert sorted((c.side, c.reason) for c in feet.contacts) == [
        ('left', 'file'), ('right', 'file'), ('right', 'file')]
    assert feet.exclusions == []
    weight = RAJAGOPAL_MASS_KG * G
    for side in ('left', 'right'):
        peak = np.nanmax(feet[side].force_n[:, 1]) / weight
        assert 1.0 <= peak <= 1.3, (side, peak)
        assert {e.event for e in feet[side].events} >= {'heel_strike', 'toe_off'}


def test_nexus_csv_devices_as_the_force_file(tmp_path: Path, walk: Recording) -> None:
    """C3D markers with the forces from a Nexus CSV export of the same trial (Devices at 1 kHz,
    no plate outline, no free moment: the file gives no moment point): the C3D's own knee moment
    within 0.005 N.m/kg RMSE (measured 1.4e-3 left / 3.7e-4 right)."""
    from test_forceplate import nexus_csv_with_devices

    csv = nexus_csv_with_devices(tmp_path)
    ref = compute_kinetics(walk)
    two = compute_kinetics(walk, forces=csv)
    assert two.feet.path == walk.path and load_ground_reactions(csv).source == 'nexus_csv'
    for side in ('left', 'right'):
        both = ref.valid[side] & two.valid[side]
        assert both.sum() >= 0.9 * ref.valid[side].sum()
        err = (two.joints.moment_nm_per_kg[side]['knee'][both, 0]
               - ref.joints.moment_nm_per_kg[side]['knee'][both, 0])
        assert np.sqrt(np.mean(err ** 2)) < 0.005, side


def test_c3d_as_the_force_file(tmp_path: Path, walk: Recording) -> None:
    """Markers from a TRC (the walk's, in its own z-up lab), forces from the C3D: the C3D's
    knee moment to 1e-5 N.m/kg (measured 1.0e-6: the TRC's 1e-5 mm rounding)."""
    trc = write_trc(tmp_path / 'walk.trc', {m: walk.markers[m] for m in walk.markers},
                    walk.rate_hz, first_frame=walk.first_frame)
    markers = load_recording(trc)
    ref = compute_kinetics(walk)
    two = compute_kinetics(markers, subject=resolve_subject(walk, None), forces=PIG_WALK)
    for side in ('left', 'right'):
        both = ref.valid[side] & two.valid[side]
        assert both.sum() >= 0.9 * ref.valid[side].sum()
        np.testing.assert_allclose(two.joints.moment_nm_per_kg[side]['knee'][both],
                                   ref.joints.moment_nm_per_kg[side]['knee'][both], atol=1e-5)
