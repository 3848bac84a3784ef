"""Nexus CSV, TRC and MATLAB readers; detection from content; one-line errors."""
from __future__ import annotations

import shutil

import numpy as np
import pytest
import scipy.io as sio

from knee_mocap.errors import FormatError, MarkerError, RecordingError
from knee_mocap.readers.c3d import C3DRead, check_parameters, read_c3d_verbose
from knee_mocap.readers.nexus_csv import write_nexus_csv
from knee_mocap.readers.trc import write_trc
from knee_mocap.recording import Recording, load_marker_index, load_recording

from conftest import PIG_WALK, STAIRS_C3D, STAIRS_CSV

LEG = ('LASI', 'RASI', 'LPSI', 'RPSI', 'LTHI', 'LKNE', 'LTIB', 'LANK', 'LHEE', 'LTOE',
       'RTHI', 'RKNE', 'RTIB', 'RANK', 'RHEE', 'RTOE')


def _one_line(exc: BaseException) -> str:
    text = str(exc)
    assert '\n' not in text
    return text


# ------------------------------------------------------------------ Nexus CSV (real export)
def test_nexus_model_outputs_equal_c3d(stairs: Recording) -> None:
    csv = load_recording(STAIRS_CSV)
    assert csv.fmt == 'csv' and csv.rate_hz == 120.0 and csv.n_frames == 323
    assert csv.first_frame == 695 == stairs.first_frame
    assert csv.subject_name == 'Test'
    assert len(csv.markers) == 0  # this export has only the Model Outputs section
    for label in ('LKneeAngles', 'RKneeAngles', 'LHipAngles', 'RPelvisAngles'):
        # the CSV stores 6 significant digits of the same values
        np.testing.assert_allclose(csv.model_outputs[label], stairs.model_outputs[label],
                                   rtol=1e-4, atol=1e-3)


def test_nexus_trajectories_round_trip(tmp_path, walk: Recording) -> None:
    path = write_nexus_csv(tmp_path / 'walk.csv', {m: walk.markers[m] for m in LEG},
                           walk.rate_hz, first_frame=walk.first_frame, subject='flatFoot',
                           model_outputs={'LKneeAnglesV': walk.model_outputs['LKneeAnglesV']})
    rec = load_recording(path)
    assert rec.fmt == 'csv' and rec.subject_name == 'flatFoot'
    assert rec.start_time_s == pytest.approx(walk.start_time_s)
    for m in LEG:
        np.testing.assert_allclose(rec.markers[m], walk.markers[m], atol=1e-8)  # 1e-5 mm text
    np.testing.assert_allclose(rec.model_outputs['LKneeAnglesV'],
                               walk.model_outputs['LKneeAnglesV'], atol=1e-5)


# ------------------------------------------------------------------ TRC and MATLAB
def test_trc_round_trip(tmp_path, walk: Recording) -> None:
    path = write_trc(tmp_path / 'walk.trc', {m: walk.markers[m] for m in LEG}, walk.rate_hz,
                     first_frame=walk.first_frame)
    rec = load_recording(path)
    assert rec.fmt == 'trc' and rec.rate_hz == 100.0 and rec.n_frames == 293
    np.testing.assert_allclose(rec.time_s, walk.time_s, atol=1e-6)
    for m in LEG:
        np.testing.assert_allclose(rec.markers[m], walk.markers[m], atol=1e-8)
    assert rec.up_axis == 2  # vertical found from pelvis-above-feet, not TRC's Y-up default


def test_mat_thesis_layout(tmp_path, walk: Recording) -> None:
    # frames x 3*markers 'Data' matrix in mm, zeros for missing (as the thesis exported it)
    data = np.concatenate([np.nan_to_num(walk.markers[m] * 1000.0) for m in LEG], axis=1)
    sio.savemat(tmp_path / 'data.mat', {'Data': data})
    index = {m: k + 1 for k, m in enumerate(LEG)}
    rec = load_recording(tmp_path / 'data.mat', marker_index=index, rate_hz=100.0)
    assert rec.fmt == 'mat'
    for m in LEG:
        np.testing.assert_allclose(rec.markers[m], walk.markers[m], atol=1e-12)
    with pytest.raises(FormatError, match='marker index map'):
        load_recording(tmp_path / 'data.mat', rate_hz=100.0)
    with pytest.raises(FormatError, match='rate'):
        load_recording(tmp_path / 'data.mat', marker_index=index)
    with pytest.raises(MarkerError, match=r"marker 'RKNE'.*outside 1\.\.16"):
        load_recording(tmp_path / 'data.mat', marker_index={'RKNE': 86}, rate_hz=100.0)


def test_mat_marker_index_yaml(tmp_path) -> None:
    (tmp_path / 'map.yaml').write_text('marker_index:\n  RKNE: 86\n  RANK: 89\n')
    assert load_marker_index(tmp_path / 'map.yaml') == {'RKNE': 86, 'RANK': 89}
    (tmp_path / 'bad.yaml').write_text('marker_index:\n  RKNE: -3\n')
    with pytest.raises(ValueError, match=r"bad.yaml: field 'marker_index.RKNE'"):
        load_marker_index(tmp_path / 'bad.yaml')


@pytest.mark.parametrize('layout', ['frames_markers_xyz', 'flat', 'xyz_markers_frames', 'fields'])
def test_mat_struct_layouts(tmp_path, walk: Recording, layout: str) -> None:
    arr = np.stack([walk.markers[m] * 1000.0 for m in LEG], axis=1)  # frames x markers x 3
    if layout == 'fields':
        content = {'Markers': {m: walk.markers[m] * 1000.0 for m in LEG}, 'FrameRate': 100.0}
    else:
        data = {'frames_markers_xyz': arr, 'flat': arr.reshape(arr.shape[0], -1),
                'xyz_markers_frames': arr.transpose(2, 1, 0)}[layout]
        content = {'trial': {'Labels': np.array(LEG, dtype=object), 'Data': data, 'Rate': 100.0}}
    sio.savemat(tmp_path / 's.mat', content)
    rec = load_recording(tmp_path / 's.mat')
    assert rec.rate_hz == 100.0
    for m in LEG:
        np.testing.assert_allclose(rec.markers[m], walk.markers[m], atol=1e-12)


# ------------------------------------------------------------------ detection from content
def test_format_detected_from_content_not_extension(tmp_path, walk: Recording) -> None:
    c3d_as_txt = tmp_path / 'walk.txt'
    shutil.copy(PIG_WALK, c3d_as_txt)
    assert load_recording(c3d_as_txt).fmt == 'c3d'
    trc = write_trc(tmp_path / 'x.trc', {'LKNE': walk.markers['LKNE']}, 100.0)
    renamed = tmp_path / 'x.c3d'
    trc.rename(renamed)
    assert load_recording(renamed).fmt == 'trc'
    csv_as_dat = tmp_path / 'stairs.dat'
    shutil.copy(STAIRS_CSV, csv_as_dat)
    assert load_recording(csv_as_dat).fmt == 'csv'
    sio.savemat(tmp_path / 'm.bin', {'Markers': {'LKNE': walk.markers['LKNE']}, 'Rate': 100.0})
    assert load_recording(tmp_path / 'm.bin').fmt == 'mat'


# ------------------------------------------------------------------ bad input, one-line errors
def test_missing_file_is_oserror(tmp_path) -> None:
    with pytest.raises(FileNotFoundError, match='nope.c3d'):
        load_recording(tmp_path / 'nope.c3d')


def test_empty_file(tmp_path) -> None:
    (tmp_path / 'empty.c3d').write_bytes(b'')
    with pytest.raises(FormatError, match=r'empty.c3d: file is empty'):
        load_recording(tmp_path / 'empty.c3d')


def test_truncated_c3d(tmp_path) -> None:
    data = PIG_WALK.read_bytes()
    (tmp_path / 't.c3d').write_bytes(data[: len(data) // 3])
    with pytest.raises(FormatError) as info:
        load_recording(tmp_path / 't.c3d')
    assert 't.c3d' in _one_line(info.value)


def test_corrupt_bytes(tmp_path) -> None:
    (tmp_path / 'noise.bin').write_bytes(np.random.default_rng(0).bytes(4000))
    with pytest.raises(FormatError, match='noise.bin: format not recognised'):
        load_recording(tmp_path / 'noise.bin')


def test_truncated_trc_names_frame(tmp_path, walk: Recording) -> None:
    path = write_trc(tmp_path / 'w.trc', {m: walk.markers[m] for m in ('LKNE', 'LANK')}, 100.0)
    lines = path.read_text().splitlines()
    lines[50] = '\t'.join(lines[50].split('\t')[:5])  # frame 45 cut short
    path.write_text('\n'.join(lines) + '\n')
    with pytest.raises(RecordingError, match=r'w.trc, frame 45: line 51 has 5 fields, expected 8'):
        load_recording(path)
    path.write_text('\n'.join(path.read_text().splitlines()[:40]) + '\n')
    with pytest.raises(FormatError, match='NumFrames'):
        load_recording(path)


def test_time_not_increasing(tmp_path, walk: Recording) -> None:
    path = write_trc(tmp_path / 'w.trc', {'LKNE': walk.markers['LKNE']}, 100.0)
    lines = path.read_text().splitlines()
    parts = lines[106].split('\t')
    parts[1] = '0.5'  # frame 101 at t=0.5 s, after frame 100 at 0.99 s
    lines[106] = '\t'.join(parts)
    path.write_text('\n'.join(lines) + '\n')
    with pytest.raises(RecordingError,
                       match=r"w.trc, field 'time', frame 101: time not increasing"):
        load_recording(path)


def test_csv_non_numeric_names_marker_and_frame(tmp_path, walk: Recording) -> None:
    path = write_nexus_csv(tmp_path / 'w.csv', {m: walk.markers[m] for m in ('LKNE', 'LANK')},
                           100.0, first_frame=1)
    lines = path.read_text().splitlines()
    cells = lines[5 + 9].split(',')
    cells[6] = 'abc'  # LANK X at frame 10
    lines[5 + 9] = ','.join(cells)
    path.write_text('\n'.join(lines) + '\n')
    with pytest.raises(RecordingError, match=r"w.csv, marker 'LANK', frame 10: .*'abc'"):
        load_recording(path)


def test_csv_wrong_columns(tmp_path, walk: Recording) -> None:
    path = write_nexus_csv(tmp_path / 'w.csv', {m: walk.markers[m] for m in ('LKNE', 'LANK')},
                           100.0)
    lines = path.read_text().splitlines()
    lines[3] = lines[3].replace('X,Y,Z', 'X,Y', 1)
    path.write_text('\n'.join(lines) + '\n')
    with pytest.raises(FormatError, match=r"w.csv, marker 'LKNE'.*not X, Y, Z"):
        load_recording(path)


def test_unknown_and_all_nan_marker(tmp_path, walk: Recording) -> None:
    markers = {m: walk.markers[m].copy() for m in ('LKNE', 'LANK', 'LTHI')}
    markers['LTHI'][:] = np.nan
    rec = load_recording(write_trc(tmp_path / 'w.trc', markers, 100.0))
    assert rec.empty_markers == ('LTHI',)
    with pytest.raises(MarkerError, match=r"w.trc, marker 'LTHI': all samples are missing"):
        rec.markers['LTHI']
    with pytest.raises(MarkerError, match=r"w.trc, marker 'XYZ': unknown marker"):
        rec.markers['XYZ']


def test_bad_parameters() -> None:
    with pytest.raises(ValueError, match='format'):
        load_recording(PIG_WALK, fmt='bvh')
    with pytest.raises(ValueError, match='max_gap_s'):
        load_recording(PIG_WALK, max_gap_s=-1)


# ------------------------------------------------------------------ crash regressions (fuzz)
# Each of these made ezc3d 1.7 segfault.  The structure check sends such a file to ezc3d in an
# isolated subprocess (which crashes there), then the header-first reader reads it without the
# damaged parameter, as BTK does (knee_mocap.readers.c3d).
def _c3d_mutant(tmp_path, src, name: str, after: bytes, shift: int, was: int, value: int,
                refusal: str, left_out: str) -> tuple[C3DRead, Recording]:
    """``src`` with the byte ``shift`` past ``after`` changed from ``was`` to ``value``: refused by
    the structure check with ``refusal``, read by the header-first reader without ``left_out``."""
    data = bytearray(src.read_bytes())
    at = data.index(after) + shift
    assert data[at] == was
    data[at] = value
    path = tmp_path / name
    path.write_bytes(bytes(data))
    with pytest.raises(FormatError, match=refusal):
        check_parameters(path)
    read = read_c3d_verbose(path)
    assert read.reader == 'header-first' and left_out in read.notes
    return read, load_recording(path)


def test_c3d_impossible_dimension_count_read_around(tmp_path, walk: Recording) -> None:
    # fuzz finding: POINT:DESCRIPTIONS with 190 dimensions (after the name: offset int16, type
    # int8, then the dimension count)
    read, rec = _c3d_mutant(tmp_path, PIG_WALK, 'dims.c3d', b'DESCRIPTIONS', 12 + 3, 2, 190,
                            r"dims.c3d, field 'DESCRIPTIONS'.*190 dimensions",
                            "parameter 'POINT:DESCRIPTIONS' left out: its record is damaged")
    assert 'ezc3d crashed (SIGSEGV) in an isolated subprocess' in read.notes
    assert (rec.n_frames, sorted(rec.markers)) == (293, sorted(walk.markers))
    np.testing.assert_array_equal(rec.markers['LKNE'], walk.markers['LKNE'])
    np.testing.assert_array_equal(rec.model_outputs['LKneeAnglesV'],
                                  walk.model_outputs['LKneeAnglesV'])


def test_mat_unknown_element_type_refused(tmp_path, walk: Recording) -> None:
    # fuzz finding: a small-element tag of type 0xFB10 made scipy.io.loadmat segfault
    sio.savemat(tmp_path / 'w.mat', {'trial': {'Labels': np.array(list(LEG), dtype=object),
                                               'Data': np.zeros((5, 16, 3)), 'Rate': 100.0}})
    data = bytearray((tmp_path / 'w.mat').read_bytes())
    tag = data.index(b'\x10\x00\x04\x00LASI')
    data[tag + 1] = 0xFB
    (tmp_path / 'w.mat').write_bytes(bytes(data))
    with pytest.raises(FormatError, match=r'w.mat: corrupt MAT-file: .*unknown data type 64272'):
        load_recording(tmp_path / 'w.mat')


def test_compressed_mat_accepted(tmp_path, walk: Recording) -> None:
    data = np.concatenate([walk.markers[m] * 1000 for m in LEG], axis=1)
    sio.savemat(tmp_path / 'c.mat', {'Data': data, 'Rate': 100.0}, do_compression=True)
    rec = load_recording(tmp_path / 'c.mat', marker_index={m: k + 1 for k, m in enumerate(LEG)})
    np.testing.assert_allclose(rec.markers['RANK'], walk.markers['RANK'], atol=1e-12)


def test_all_sample_c3d_files_pass_structure_checks() -> None:
    from conftest import DATA

    for f in sorted(DATA.glob('*/*.c3d')):
        assert load_recording(f).n_frames > 0


def test_nexus_devices_section_and_bare_labels(tmp_path) -> None:
    text = ('Devices\n1000\n,,Force Plate 1 - Force,,\nFrame,Sub Frame,Fx,Fy,Fz\n,,N,N,N\n'
            '1,0,1.5,2,3\n1,1,1.6,2,3\n\n'
            'Trajectories\n100\n,,LKNE,,,LANK,,\nFrame,Sub Frame,X,Y,Z,X,Y,Z\n'
            ',,mm,mm,mm,mm,mm,mm\n'
            '1,0,10,20,500,30,40,90\n2,0,11,20,500,,,\n3,0,12,20,500,32,40,90\n')
    (tmp_path / 'd.csv').write_text(text)
    rec = load_recording(tmp_path / 'd.csv')
    assert rec.analog_rate_hz == 1000.0
    np.testing.assert_allclose(rec.analogs['Force Plate 1 - Force.Fx'], [1.5, 1.6])
    np.testing.assert_allclose(rec.markers['LKNE'][:, 0], [0.010, 0.011, 0.012])
    # frame 2 of LANK is blank: a 1-frame interior gap, spline-filled (linear here: 31 mm)
    assert rec.markers['LANK'][1, 0] == pytest.approx(0.031)
    assert [(g.marker, g.start, g.filled) for g in rec.gaps] == [('LANK', 1, True)]
    bad = text.replace('3,0,12', '2,0,12')
    (tmp_path / 'b.csv').write_text(bad)
    with pytest.raises(RecordingError, match=r"b.csv, field 'Frame', frame 2: .*not increasing"):
        load_recording(tmp_path / 'b.csv')


def test_c3d_parameter_turned_group_read_around(tmp_path, stairs: Recording) -> None:
    # fuzz finding: the group-id byte of POINT:MOMENT_UNITS flipped negative turns the parameter
    # into a group whose description length (0xFF) runs past the record
    read, rec = _c3d_mutant(tmp_path, STAIRS_C3D, 'grp.c3d', b'MOMENT_UNITS', -1, 3, 131,
                            r"grp.c3d, field 'MOMENT_UNITS'.*overruns",
                            "group 'MOMENT_UNITS' left out: its record is damaged")
    assert 'ezc3d crashed (SIGSEGV) in an isolated subprocess' in read.notes
    assert (rec.n_frames, sorted(rec.markers)) == (323, sorted(stairs.markers))
    np.testing.assert_array_equal(rec.markers['RKNE'], stairs.markers['RKNE'])


def test_c3d_scalar_labels_read_as_unnamed(tmp_path) -> None:
    # fuzz finding: POINT:LABELS with 0 dimensions (a scalar character): the labels are lost, the
    # 239 trajectories are read under BTK's names for unlabelled points
    _, rec = _c3d_mutant(tmp_path, STAIRS_C3D, 'lab.c3d', b'LABELS', 6 + 3, 2, 0,
                         r"lab.c3d, field '(POINT:)?LABELS'",
                         "parameter 'POINT:LABELS' left out: not a list of text")
    assert rec.n_frames == 323 and 'uname*1' in rec.markers
    with pytest.raises(MarkerError, match=r"lab.c3d, marker 'LKNE': unknown marker"):
        rec.markers['LKNE']
