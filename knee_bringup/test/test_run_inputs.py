"""What a run takes from its recording by default (knee_bringup.run_inputs, shared by knee demo,
knee launch and knee simulate): the ground loads and the recording's own subject where the
recording has them, a note naming what is missing where it does not; and the demo's table."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from knee_bringup import run_inputs
from knee_bringup.cli import main
from knee_bringup.demo import format_summary, pass_through
from knee_bringup.run_inputs import resolve_run_inputs
from knee_mocap.recording import bundled_recording
from knee_model.subject import load_subject, write_subject

REPO = Path(__file__).resolve().parents[2]
#: a Nexus CSV export: markers only, no PROCESSING group, no force plates (tests/data/PROVENANCE.md)
STAIRS_CSV = REPO / 'tests' / 'data' / 'vicon-nexus-stairs' / 'Movement_trial.csv'


def _parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    parser.add_argument('--side', default='left')
    run_inputs.add_arguments(parser)
    return parser.parse_args(argv)


def test_the_bundled_walk_gives_its_own_subject_and_the_ground_loads(tmp_path: Path) -> None:
    """The bundled walk has force plates under both feet and PROCESSING values: by default a run
    has the ground loads and a subject made from the recording itself (Bodymass 74 kg, Height
    1760 mm; thigh and shank from its Plug-in Gait joint centres, 0.30-0.50 m each)."""
    inputs = run_inputs.inputs_from_args(_parse([]), bundled_recording())
    assert inputs.stance and inputs.subject_file is None and inputs.notes == ()
    subject = inputs.own_subject
    assert subject is not None and inputs.subject() is subject
    assert subject.body_mass_kg == pytest.approx(74.0) and subject.height_m == pytest.approx(1.76)
    for side in ('left', 'right'):
        leg = subject.leg(side)
        assert 0.30 <= leg.thigh_length_m <= 0.50 and 0.30 <= leg.shank_length_m <= 0.50
    assert "own subject (74 kg, 1.76 m)" in inputs.describe(tmp_path)
    assert 'ground loads from the force plates' in inputs.describe(tmp_path)
    # a subject file given, the reference subject asked for, the loads turned off
    given = write_subject(subject, tmp_path / 'given.yaml')
    chosen = run_inputs.inputs_from_args(_parse(['--subject', str(given), '--no-stance']),
                                         bundled_recording())
    assert chosen.subject() == given.absolute() and chosen.own_subject is None
    assert not chosen.stance and 'leg in the air' in chosen.describe(tmp_path)
    reference = run_inputs.inputs_from_args(_parse(['--reference-subject']), bundled_recording())
    assert reference.subject() is None and reference.stance
    assert reference.describe(tmp_path).startswith('the reference subject')
    # the right foot's first stance is on no plate: the loads, and a note of the frames without
    right = resolve_run_inputs(bundled_recording(), 'right')
    assert right.stance and len(right.notes) == 1
    assert "right foot's load is unknown in 60 of the 216 frames" in right.notes[0]
    assert 'PiG_Motion3_FF.c3d' in right.notes[0]
    # a stream without loads to preview (knee launch --measurement imu): none unless asked
    assert not run_inputs.inputs_from_args(_parse([]), bundled_recording(),
                                           loads_by_default=False).stance
    assert run_inputs.inputs_from_args(_parse(['--stance']), bundled_recording(),
                                       loads_by_default=False).stance
    with pytest.raises(SystemExit):          # one or the other
        _parse(['--subject', str(given), '--reference-subject'])
    with pytest.raises(SystemExit):
        _parse(['--stance', '--no-stance'])


def test_a_recording_without_plates_or_processing_says_what_it_lacks() -> None:
    inputs = resolve_run_inputs(STAIRS_CSV, 'left')
    assert inputs.subject() is None and not inputs.stance
    notes = inputs.notes
    assert len(notes) == 2
    assert 'Bodymass' in notes[0] and 'reference subject' in notes[0]
    assert 'force plates' in notes[1] and 'without the ground loads' in notes[1]
    assert all(str(STAIRS_CSV.name) in n for n in notes)
    # asked for, the ground loads it lacks are a one-line error naming the file
    with pytest.raises(ValueError, match=f'{STAIRS_CSV.name}.*--stance needs them'):
        resolve_run_inputs(STAIRS_CSV, 'left', stance=True)


def test_the_graph_takes_the_loads_as_its_nodes_compute_them(tmp_path: Path) -> None:
    """A walk with force plates but no PROCESSING Bodymass, and a subject file that gives it:
    offline (``knee simulate``) the kinetics take the file's mass, so the loads are on; the ROS
    graph's mocap node and controller compute them from the recording alone, which cannot, so
    ``knee launch`` runs without them and says why (and ``--stance`` there is a one-line error
    before any process starts)."""
    import ezc3d
    c3d = ezc3d.c3d(str(bundled_recording()))
    del c3d['parameters']['PROCESSING']['Bodymass']
    walk = tmp_path / 'no_mass.c3d'
    c3d.write(str(walk))
    own = resolve_run_inputs(bundled_recording(), 'left').own_subject
    assert own is not None
    subject = write_subject(own, tmp_path / 'me.yaml')
    assert resolve_run_inputs(walk, 'left', subject).stance                 # offline
    graph = resolve_run_inputs(walk, 'left', subject, graph=True)
    assert not graph.stance and len(graph.notes) == 1
    assert 'no_mass.c3d' in graph.notes[0] and 'without the ground loads' in graph.notes[0]
    with pytest.raises(ValueError, match='no_mass.c3d.*--stance needs them'):
        resolve_run_inputs(walk, 'left', subject, stance=True, graph=True)


def test_an_accelerometer_log_has_neither(tmp_path: Path) -> None:
    """An accelerometer log (``knee launch --measurement imu --input LOG``) holds no markers to
    make a subject from and no force plates: the reference subject, the leg in the air, both
    said; ``--stance`` with it is a one-line error."""
    from knee_mocap.accel import write_accelerometer_log
    from knee_mocap.recording import load_recording
    from knee_mocap.virtual_imu import virtual_accelerometer_log
    log = virtual_accelerometer_log(load_recording(bundled_recording()), sides=('left',))
    assert log.counts is not None
    path = write_accelerometer_log(tmp_path / 'imu.csv', log.time_s, log.counts, unit='counts',
                                   rate_hz=log.rate_hz, params=log.params)
    inputs = resolve_run_inputs(path, 'left')
    assert inputs.subject() is None and not inputs.stance and len(inputs.notes) == 2
    assert all('imu.csv: an accelerometer log' in n for n in inputs.notes)
    assert resolve_run_inputs(path, 'left', reference_subject=True, stance=False).notes == ()
    with pytest.raises(ValueError, match='imu.csv: an accelerometer log has no force plates'):
        resolve_run_inputs(path, 'left', stance=True)


def test_simulate_defaults_to_the_recordings_subject_and_loads(tmp_path: Path) -> None:
    """``knee simulate`` with no options: the recording's own subject, written into the run
    directory and named in the summary, and the ground loads in the plant."""
    out = tmp_path / 'run'
    assert main(['simulate', '--mode', 'healthy', '--out', str(out), '--no-compile']) == 0
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['subject'] == {'name': 'PiG_Motion3_FF', 'file': str(out / 'subject.yaml'),
                                  'origin': 'recording'}
    assert load_subject(out / 'subject.yaml').body_mass_kg == pytest.approx(74.0)
    assert summary['body_mass_kg'] == pytest.approx(74.0)
    assert summary['exogenous_inputs']['signals'][-3:] == [
        'ankle_force_anterior_n', 'ankle_force_proximal_n', 'ankle_moment_nm']
    assert summary['knee_rmse_deg'] <= 1.5 and summary['solver_failures'] == 0
    # the reference subject, asked for, is named as such
    ref = tmp_path / 'ref'
    assert main(['simulate', '--mode', 'healthy', '--reference-subject', '--no-stance',
                 '--out', str(ref), '--no-compile']) == 0
    summary = json.loads((ref / 'summary.json').read_text())
    assert summary['subject'] == {'name': 'reference', 'file': None, 'origin': 'reference'}
    assert summary['body_mass_kg'] == pytest.approx(80.6) and 'exogenous_inputs' not in summary
    assert not (ref / 'subject.yaml').exists()


def test_the_demo_passes_its_recording_options_to_launch(tmp_path: Path) -> None:
    from knee_bringup.demo import add_arguments
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    assert pass_through(parser.parse_args([])) == ['--side', 'left']
    f = tmp_path / 's.yaml'
    argv = pass_through(parser.parse_args(['--side', 'right', '--input', 'x.c3d', '--subject',
                                           str(f), '--no-stance']))
    assert argv == ['--side', 'right', '--input', 'x.c3d', '--subject', str(f), '--no-stance']
    assert pass_through(parser.parse_args(['--reference-subject', '--stance']))[2:] == [
        '--reference-subject', '--stance']


def test_table_shows_the_subject_and_the_knee_moment() -> None:
    table = format_summary({'healthy': {'body_mass_kg': 74.0, 'knee_moment_rmse_nm_per_kg': 0.0742},
                            'orthosis': {'body_mass_kg': 74.0, 'knee_moment_rmse_nm_per_kg': None}})
    row = next(line for line in table.splitlines() if line.startswith('knee moment RMSE'))
    assert row.split()[-2:] == ['0.074', '-']
    assert next(line for line in table.splitlines() if 'body mass' in line).split()[-2:] == ['74.0', '74.0']


def test_a_missing_recording_leaves_no_demo_directory(tmp_path: Path) -> None:
    import argparse

    from knee_bringup.demo import add_arguments, run
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    out = tmp_path / 'demo'
    args = parser.parse_args(['--input', str(tmp_path / 'missing.c3d'), '--out', str(out)])
    with pytest.raises(OSError, match='missing.c3d'):
        run(args)
    assert not out.exists()
