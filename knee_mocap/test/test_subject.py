"""Subject measurements: C3D PROCESSING conversion and YAML subject files."""
from __future__ import annotations

from dataclasses import asdict

import numpy as np
import pytest

from knee_mocap.angles import compute_knee_angles
from knee_mocap.errors import SubjectError
from knee_mocap.recording import Recording, config_dir, load_recording
from knee_mocap.subject import from_processing, load_subject

from conftest import PIG_WALK


def test_processing_to_si(walk: Recording) -> None:
    s = from_processing(walk.subject)
    assert s.left.leg_length_m == pytest.approx(0.920)
    assert s.left.knee_width_m == pytest.approx(0.102)
    assert s.right.ankle_width_m == pytest.approx(0.070)
    assert s.inter_asis_m == pytest.approx(0.245236, abs=1e-6)
    assert s.body_mass_kg == 74.0 and s.height_m == pytest.approx(1.76)
    assert s.marker_diameter_m == 0.014


def test_example_yaml_and_ros_form(tmp_path) -> None:
    s = load_subject(config_dir() / 'subject_example.yaml')
    assert s.left.knee_width_m == 0.102
    body = (config_dir() / 'subject_example.yaml').read_text()
    ros = 'subject:\n  ros__parameters:\n' + ''.join('    ' + ln + '\n'
                                                     for ln in body.splitlines())
    (tmp_path / 'ros.yaml').write_text(ros)
    assert load_subject(tmp_path / 'ros.yaml') == s


def test_wider_knee_changes_angles_as_expected(tmp_path, walk: Recording) -> None:
    # a wider knee moves the chord KJC medially; flexion changes but stays physiological
    text = (config_dir() / 'subject_example.yaml').read_text().replace(
        'knee_width_m: 0.102', 'knee_width_m: 0.130')
    (tmp_path / 's.yaml').write_text(text)
    wide = compute_knee_angles(walk, 'pig', subject=load_subject(tmp_path / 's.yaml'))
    base = compute_knee_angles(walk, 'pig')
    d = np.degrees(wide.flexion_rad['left'] - base.flexion_rad['left'])
    assert 0.05 < np.nanmax(np.abs(d)) < 10.0


@pytest.mark.parametrize('text,needle', [
    ('left: {leg_length_m: 0.9, knee_width_m: 0.1}\n', "field 'left'"),
    ('left: {leg_length_m: 0.9, knee_width_m: 0.1, ankle_width_m: 0.07, toe_m: 1}\n'
     'right: {leg_length_m: 0.9, knee_width_m: 0.1, ankle_width_m: 0.07}\n', "'left.toe_m'"),
    ('colour: red\n', "unknown field 'colour'"),
    ('left: {leg_length_m: tall, knee_width_m: 0.1, ankle_width_m: 0.07}\n'
     'right: {leg_length_m: 0.9, knee_width_m: 0.1, ankle_width_m: 0.07}\n',
     "field 'left.leg_length_m' must be a number"),
    ('left: [1, 2\n', 'not valid YAML'),
    ('left: {leg_length_m: 9.0, knee_width_m: 0.1, ankle_width_m: 0.07}\n'
     'right: {leg_length_m: 0.9, knee_width_m: 0.1, ankle_width_m: 0.07}\n',
     "field 'left.leg_length_m' = 9.0 m"),
])
def test_yaml_errors_name_field(tmp_path, text: str, needle: str) -> None:
    (tmp_path / 'bad.yaml').write_text(text)
    with pytest.raises(SubjectError) as info:
        load_subject(tmp_path / 'bad.yaml')
    assert needle in str(info.value) and 'bad.yaml' in str(info.value)
    assert '\n' not in str(info.value)


def test_missing_processing_names_field() -> None:
    values = dict(load_recording(PIG_WALK).subject)
    del values['RKneeWidth']
    with pytest.raises(SubjectError, match="field 'RKneeWidth' missing"):
        from_processing(values)


def test_no_processing_group_needs_subject_file(tmp_path, walk: Recording) -> None:
    from knee_mocap.readers.trc import write_trc

    path = write_trc(tmp_path / 'w.trc', {k: walk.markers[k] for k in (
        'LASI', 'RASI', 'LPSI', 'RPSI', 'LTHI', 'LKNE', 'LTIB', 'LANK')}, 100.0)
    rec = load_recording(path)
    with pytest.raises(SubjectError, match=r'left.leg_length_m \(PROCESSING LLegLength\).*'
                       r'give a subject file \(--subject.*--method three_point'):
        compute_knee_angles(rec, 'pig')
    subject = load_subject(config_dir() / 'subject_example.yaml')
    ka = compute_knee_angles(rec, 'pig', subject=subject)
    ref = compute_knee_angles(walk, 'pig', sides=('left',))
    np.testing.assert_allclose(ka.flexion_rad['left'], ref.flexion_rad['left'], atol=1e-6)


def _knee_subject_text(values: dict[str, float], extra_left: str = '') -> str:
    """A subject file in the layout `knee subject` writes (knee_model.subject), with the walk's
    PROCESSING values (mm -> m) and the knee model's segment lengths."""
    def leg(p: str, extra: str = '') -> str:
        return (f'    leg_length_m: {values[p + "LegLength"] / 1000}\n'
                f'    knee_width_m: {values[p + "KneeWidth"] / 1000}\n'
                f'    ankle_width_m: {values[p + "AnkleWidth"] / 1000}\n'
                f'    asis_trochanter_m: {values[p + "AsisTrocanterDistance"] / 1000}\n'
                f'    tibial_torsion_rad: 0.0\n    thigh_rotation_rad: 0.0\n'
                f'    thigh_length_m: 0.40\n    shank_length_m: 0.43\n' + extra)
    return ('subject:\n  name: walker\n'
            f'  body_mass_kg: {values["Bodymass"]}\n  height_m: {values["Height"] / 1000}\n'
            f'  left:\n{leg("L", extra_left)}  right:\n{leg("R")}'
            f'  inter_asis_m: {values["InterAsisDistance"] / 1000}\n'
            '  marker_diameter_m: null\n  source: PiG_Calibration3_FF.c3d\n')


def test_knee_subject_layout_gives_the_processing_measurements(tmp_path, walk: Recording) -> None:
    # both layouts: the `knee subject` file (subject: mapping, knee-model fields skipped, null
    # marker diameter = the Plug-in Gait default) and the PiG layout give from_processing's values
    (tmp_path / 'subject.yaml').write_text(_knee_subject_text(walk.subject))
    s = load_subject(tmp_path / 'subject.yaml')
    assert s == from_processing(walk.subject)
    ka = compute_knee_angles(walk, 'pig', subject=s)
    ref = compute_knee_angles(walk, 'pig')
    for side in ('left', 'right'):
        np.testing.assert_allclose(np.degrees(ka.flexion_rad[side]),
                                   np.degrees(ref.flexion_rad[side]), atol=1e-9)
    example = load_subject(config_dir() / 'subject_example.yaml')
    for side in ('left', 'right'):   # the example file: the same values rounded to 1 um
        assert asdict(example.side(side)) == pytest.approx(asdict(s.side(side)), abs=1e-6)
    assert example.inter_asis_m == pytest.approx(s.inter_asis_m, abs=1e-6)


@pytest.mark.parametrize('extra, edit, needle', [
    ('    toe_m: 1\n', lambda t: t, "unknown field 'subject.left.toe_m'"),
    ('', lambda t: t.replace('  name: walker\n', '  colour: red\n'), "unknown field 'subject.colour'"),
    ('', lambda t: t.replace('    knee_width_m: 0.102\n', '    knee_width_m: wide\n', 1),
     "field 'subject.left.knee_width_m' must be a number"),
    ('', lambda t: t.replace('  left:\n', '  lft:\n'), "unknown field 'subject.lft'"),
    ('', lambda t: t.replace('    ankle_width_m: 0.07\n', '', 1), "field 'subject.left'"),
    ('', lambda t: t.replace('    leg_length_m: 0.92\n', '    leg_length_m: 9.2\n', 1),
     "field 'left.leg_length_m' = 9.2 m"),
])
def test_knee_subject_layout_errors_name_the_field(tmp_path, walk: Recording, extra, edit,
                                                   needle) -> None:
    good = _knee_subject_text(walk.subject)
    bad = edit(_knee_subject_text(walk.subject, extra_left=extra))
    assert bad != good
    p = tmp_path / 'bad.yaml'
    p.write_text(bad)
    with pytest.raises(SubjectError) as info:
        load_subject(p)
    assert needle in str(info.value) and 'bad.yaml' in str(info.value)
    assert '\n' not in str(info.value)
