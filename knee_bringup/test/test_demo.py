"""knee demo's choice of run options for a recording: the stance inputs and the recording's own
subject where the recording has them, a note naming what is missing where it does not."""
from __future__ import annotations

from pathlib import Path

import pytest

from knee_bringup.demo import format_summary, recording_setup
from knee_model.subject import load_subject

REPO = Path(__file__).resolve().parents[2]
#: a Nexus CSV export: markers only, no PROCESSING group, no force plates (tests/data/PROVENANCE.md)
STAIRS_CSV = REPO / 'tests' / 'data' / 'vicon-nexus-stairs' / 'Movement_trial.csv'


def test_bundled_walk_runs_with_stance_and_its_own_subject(tmp_path: Path) -> None:
    """The bundled walk has force plates under both feet and PROCESSING values: the demo runs
    with --stance and a subject file made from the recording itself (Bodymass 74 kg, Height
    1760 mm; thigh and shank from its Plug-in Gait joint centres, 0.30-0.50 m each)."""
    argv, notes = recording_setup(None, 'left', tmp_path, True, None)
    subject_file = tmp_path / 'subject.yaml'
    assert argv == ['--subject', str(subject_file), '--stance']
    subject = load_subject(subject_file)
    assert subject.body_mass_kg == pytest.approx(74.0) and subject.height_m == pytest.approx(1.76)
    for side in ('left', 'right'):
        leg = subject.leg(side)
        assert 0.30 <= leg.thigh_length_m <= 0.50 and 0.30 <= leg.shank_length_m <= 0.50
    assert any('74 kg' in n for n in notes)
    # --no-stance, and a subject given: neither is added
    given = tmp_path / 'given.yaml'
    given.write_text(subject_file.read_text())
    assert recording_setup(None, 'left', tmp_path / 'x', False, given) == (['--subject', str(given)], [])


def test_a_recording_without_plates_or_processing_says_what_it_lacks(tmp_path: Path) -> None:
    argv, notes = recording_setup(STAIRS_CSV, 'left', tmp_path, True, None)
    assert argv == [] and not (tmp_path / 'subject.yaml').exists()
    assert len(notes) == 2
    assert 'Bodymass' in notes[0] and 'reference subject' in notes[0]
    assert 'force plates' in notes[1] and 'without the ground loads' in notes[1]
    assert all(str(STAIRS_CSV.name) in n for n in notes)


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
