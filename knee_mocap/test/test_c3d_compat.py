"""The c3d.org sample corpus (tests/data/c3d-compat, see tests/data/PROVENANCE.md): every C3D file
of the folder loads, with the outcome written down below, or is refused with a one-line reason.

The folder is BTK's and c3d.org's compatibility set: every processor format (Intel, DEC,
MIPS/SGI), integer and float data, header-vs-parameter disagreements and damaged parameter
sections.  Reference numbers are BTK's (its C3DFileReaderTest) where it gives them.  The force
plates of sample10 (TYPE-2/TYPE-4, the spreadsheet) and sample15 (Peak TYPE-3) are tested in
test_forceplate.py (test_spreadsheet_type2_type4, test_sample10_files_type2_vs_type4,
test_sample15_peak_type3).
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from knee_mocap.errors import FormatError
from knee_mocap.readers.c3d import ezc3d_isolated, read_c3d_verbose
from knee_mocap.readers.c3d_layout import DEC, INTEL, MIPS, plan_layout, read_data
from knee_mocap.recording import load_recording

from conftest import DATA

CORPUS = DATA / 'c3d-compat'
EZ, HF = 'ezc3d', 'header-first'

#: file -> (markers loaded, frames, point rate Hz, analog channels loaded, reader, ezc3d 1.7.2
#: alone reads it without an error).  Markers: labelled trajectories, a label given twice counted
#: once (MACsample's 4-character labels, BTS's duplicates in sample28), model outputs apart; the
#: analog count is that of distinct labels.
EXPECTED: dict[str, tuple[int, int, float, int, str, bool]] = {
    'sample01/Eb015pi.c3d': (26, 450, 50.0, 16, EZ, True),  # Intel integer
    'sample01/Eb015pr.c3d': (26, 450, 50.0, 16, EZ, True),  # Intel float
    'sample01/Eb015si.c3d': (26, 450, 50.0, 16, HF, False),  # MIPS/SGI integer
    'sample01/Eb015sr.c3d': (26, 450, 50.0, 16, HF, False),  # MIPS/SGI float
    'sample01/Eb015vi.c3d': (26, 450, 50.0, 16, EZ, True),  # DEC integer
    'sample01/Eb015vr.c3d': (26, 450, 50.0, 16, EZ, True),  # DEC float
    'sample02/DEC_INT.C3D': (36, 89, 50.0, 16, EZ, True),
    'sample02/Dec_real.c3d': (36, 89, 50.0, 16, EZ, True),
    'sample02/pc_int.c3d': (36, 89, 50.0, 16, EZ, True),
    'sample02/pc_real.c3d': (36, 89, 50.0, 16, EZ, True),
    'sample02/sgi_int.c3d': (36, 89, 50.0, 16, HF, False),  # + POINT:LABELS offset byte-swapped
    'sample02/sgi_real.c3d': (36, 89, 50.0, 16, HF, False),
    'sample04/sub_labels.c3d': (52, 333, 60.0, 36, EZ, True),  # DEC; 114 points, outputs apart
    'sample06/MACsample.c3d': (17, 180, 60.0, 7, HF, False),  # MIPS; POINT:SCALE != header
    'sample08/TESTAPI.c3d': (26, 450, 50.0, 16, EZ, True),
    'sample08/TESTBPI.c3d': (26, 450, 50.0, 16, EZ, True),  # parameters at block 11
    'sample08/TESTCPI.c3d': (26, 450, 50.0, 16, EZ, True),  # 9 spare blocks before the data
    'sample08/TESTDPI.c3d': (26, 450, 50.0, 16, EZ, True),
    'sample09/PlugInC3D.c3d': (54, 281, 60.0, 36, EZ, True),  # Vicon Workstation + Plug-in Gait
    'sample10/TYPE-2.C3D': (13, 199, 60.0, 6, EZ, True),  # parameters of an undefined group
    'sample10/TYPE-4.C3D': (13, 199, 60.0, 6, EZ, True),
    'sample10/type-2a.c3d': (21, 360, 60.0, 20, EZ, True),
    'sample10/type-4a.c3d': (21, 360, 60.0, 20, EZ, True),
    'sample13/Dance.c3d': (40, 499, 65.0533447265625, 8, HF, False),  # ANALOG:OFFSET floats
    'sample13/golfswing.c3d': (29, 514, 107.5268783569336, 8, HF, False),
    'sample15/FP1.C3D': (8, 480, 60.0, 12, EZ, True),  # parameters past their block count
    'sample15/FP2.C3D': (8, 480, 60.0, 12, EZ, True),
    'sample18/bad_parameter_section.c3d': (27, 332, 120.0, 25, HF, False),  # runs into the data
    'sample20/phasespace_sample.c3d': (39, 701, 30.0, 0, HF, True),  # no parameters at all
    'sample21/sample21.c3d': (10, 574, 60.0, 12, EZ, True),  # rates as the file gives them
    'sample22/BKINtechnologies.c3d': (2, 5065, 1000.0, 20, HF, False),  # 163-char description
    'sample24/MotionMonitorC3D.c3d': (7, 840, 140.0, 9, EZ, True),  # header word 3 = channels
    'sample28/dynamic.C3D': (23, 296, 100.0, 6, HF, True),  # no ANALOG:RATE, POINT:SCALE ...
    'sample28/standing.C3D': (25, 200, 100.0, 6, HF, True),
    'sample28/type1.C3D': (28, 296, 100.0, 6, HF, True),
}
#: file -> the reason it is refused (a fragment of the one-line error); none of the corpus is
REFUSED: dict[str, str] = {}


def test_every_file_of_the_folder_is_listed() -> None:
    on_disk = {str(p.relative_to(CORPUS)) for p in CORPUS.rglob('*') if p.suffix.lower() == '.c3d'}
    assert on_disk == set(EXPECTED) | set(REFUSED)
    assert len(on_disk) == 35
    assert sum(ez for *_, ez in EXPECTED.values()) == 26  # what ezc3d 1.7.2 alone reads


@pytest.mark.timeout(60)
@pytest.mark.parametrize('name', sorted(EXPECTED))
def test_corpus_file_loads(name: str) -> None:
    n_markers, n_frames, rate, n_analogs, reader, _ = EXPECTED[name]
    read = read_c3d_verbose(CORPUS / name)
    assert read.reader == reader
    assert all('\n' not in note for note in read.notes)
    rec = load_recording(CORPUS / name)
    assert (len(rec.markers), rec.n_frames, rec.rate_hz, len(rec.analogs)) == (
        n_markers, n_frames, rate, n_analogs)
    assert rec.fmt == 'c3d' and rec.time_s[-1] == pytest.approx((n_frames - 1) / rate)
    # plausible trajectories (lab coordinates within 10 m) wherever a sample is valid
    for xyz in rec.markers.values():
        assert np.nanmax(np.abs(xyz)) < 10.0


def test_refused_files_say_why() -> None:
    for name, reason in REFUSED.items():
        with pytest.raises(FormatError) as info:
            load_recording(CORPUS / name)
        assert '\n' not in str(info.value) and reason in str(info.value)
    assert not REFUSED  # every file of the corpus loads: in particular all that ezc3d reads


@pytest.mark.parametrize('name', sorted(n for n, e in EXPECTED.items() if e[4] == EZ))
def test_header_first_reader_equals_ezc3d(name: str) -> None:
    """Where ezc3d reads the file, the second path reads the same numbers (DEC floats too)."""
    import ezc3d

    ez = ezc3d.c3d(str(CORPUS / name), extract_forceplat_data=False)
    ours = read_data(plan_layout(CORPUS / name))
    for key in ('points', 'analogs'):
        a, b = np.asarray(ez['data'][key]), ours['data'][key]
        assert a.shape == b.shape
        if key == 'points':
            a, b = a[:3], b[:3]
        np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-9)
    assert ours['parameters']['POINT']['LABELS']['value'] == \
        ez['parameters']['POINT']['LABELS']['value']


def test_processor_formats_give_the_same_data() -> None:
    """sample01: one recording in the six formats; BTK's reference values (mm) of Eb015*."""
    files = {proc: CORPUS / 'sample01' / f'Eb015{proc}.c3d'
             for proc in ('pi', 'pr', 'si', 'sr', 'vi', 'vr')}
    assert [plan_layout(files[p]).processor for p in ('pi', 'vi', 'si')] == [INTEL, DEC, MIPS]
    ref = load_recording(files['pi'])
    for proc, path in files.items():
        rec = load_recording(path)
        for name in ref.markers:  # integer data: the same; float: within float precision
            np.testing.assert_allclose(rec.markers[name], ref.markers[name], atol=2e-7)
        assert rec.markers['RFT1'][8, 0] * 1000 == pytest.approx(250.4166, abs=1e-3)
        assert list(rec.markers)[17] == 'RTH4'
        np.testing.assert_allclose(rec.markers['RTH4'][16] * 1000, [285.0, 222.4166, 564.4166],
                                   atol=1e-3)
        ch1 = rec.analogs[list(rec.analogs)[0]]
        np.testing.assert_allclose(ch1[:2], [-26.6599, -25.8], atol=1e-3)
        assert rec.analog_rate_hz == 200.0


@pytest.mark.parametrize('name,y', [('sgi_int', 523.5606), ('sgi_real', 523.8417),
                                    ('DEC_INT', 523.8418), ('pc_int', 523.5606)])
def test_sample02_values(name: str, y: float) -> None:
    """BTK's values for sample02: RSK1 at frame 16 (mm) and the force channel FZ1."""
    path = next((CORPUS / 'sample02').glob(name + '.*'))
    rec = load_recording(path)
    np.testing.assert_allclose(rec.markers['RSK1'][16] * 1000, [384.0944, y, 311.2683], atol=1e-3)
    np.testing.assert_allclose(rec.analogs['FZ1'][[15, 39]], [8.9280, 5.952], atol=1e-3)


def test_mips_labels_offset_and_scale() -> None:
    """sgi_*: the last parameter's offset is written in the other byte order (it points into the
    data, where the walk stops, as BTK's does); MACsample: POINT:SCALE disagrees with the header,
    whose scale (BTK's choice) puts the shoulder markers 1.5 m above the heels."""
    read = read_c3d_verbose(CORPUS / 'sample02' / 'sgi_int.c3d')
    assert "the offset after 'LABELS' points past the parameter section: the parameters end" \
        ' there' in read.notes
    mac = read_c3d_verbose(CORPUS / 'sample06' / 'MACsample.c3d')
    assert 'POINT:SCALE 0.0215412 differs from the header (0.0551136): the header is used' \
        in mac.notes
    rec = load_recording(CORPUS / 'sample06' / 'MACsample.c3d')
    rise = np.nanmedian(rec.markers['RSHO'][:, 2] - rec.markers['RHEE'][:, 2])
    assert 1.3 < rise < 1.6


def test_sample28_read_in_step() -> None:
    """Without ANALOG:RATE, ezc3d drops the 6 analog samples per frame the header declares and
    reads the points out of step (median frame-to-frame step 0.55 m); the header-first reader
    keeps them in step (0.014 m at 100 Hz: walking)."""
    import ezc3d

    path = CORPUS / 'sample28' / 'dynamic.C3D'
    read = read_c3d_verbose(path)
    assert ('ezc3d read 34 points x 296 frames and 0 analog channels where the header and the'
            ' file size give 34 x 296 and 6') in read.notes
    bad = np.asarray(ezc3d.c3d(str(path))['data']['points'])[:3] / 1000
    rec = load_recording(path)

    def median_step(tracks: list[np.ndarray]) -> float:
        return float(np.nanmedian(np.concatenate(
            [np.linalg.norm(np.diff(t, axis=0), axis=1) for t in tracks])))

    ez_step = median_step([bad[:, i, :].T for i in range(bad.shape[1])])
    assert ez_step > 0.3
    assert median_step(list(rec.markers.values())) == pytest.approx(0.01396, abs=1e-4)
    assert sorted(rec.analogs) == ['Fx1', 'Fy1', 'Fz1', 'Mz1', 'Px1', 'Py1']


def test_sample24_analog_layout_from_the_file_size() -> None:
    """MotionMonitor writes the channel count (16) into header word 3, which is the number of
    analog samples per frame (16 x 7); the header-first reader takes the layout that fills the
    file, the one ezc3d reads."""
    plan = plan_layout(CORPUS / 'sample24' / 'MotionMonitorC3D.c3d')
    assert (plan.n_points, plan.n_channels, plan.per_frame) == (8, 16, 7)
    assert 'header word 3 (16 analog samples per frame) is not a multiple of word 10 (7 per' \
        ' channel)' in plan.notes


def test_damaged_and_missing_parameters() -> None:
    """sample18: the parameter section runs into the data section (EVENT:LABELS is cut by it);
    sample20: no parameters, trajectories under BTK's names; sample13: POINT:DATA_START 0, the
    header gives the data; sample22: ezc3d (isolated) fails at once under the memory limit,
    where in this process it took 15-40 s."""
    read = read_c3d_verbose(CORPUS / 'sample18' / 'bad_parameter_section.c3d')
    assert "parameter 'EVENT:LABELS' left out: its record is damaged" in read.notes
    assert read.notes[0].startswith('structure check:')
    assert read.notes[1].startswith('ezc3d:')
    rec = load_recording(CORPUS / 'sample18' / 'bad_parameter_section.c3d')
    assert rec.analog_rate_hz == 1200.0 and rec.events == []
    assert set(rec.empty_markers) | set(rec.markers) == {f'P{i}' for i in range(1, 46)}

    rec = load_recording(CORPUS / 'sample20' / 'phasespace_sample.c3d')
    assert set(rec.markers) | set(rec.empty_markers) == {f'uname*{i}' for i in range(1, 41)}

    dance = plan_layout(CORPUS / 'sample13' / 'Dance.c3d')
    assert dance.data_start == 8 and dance.params['POINT']['DATA_START']['value'][0] == 0

    start = time.perf_counter()
    read = read_c3d_verbose(CORPUS / 'sample22' / 'BKINtechnologies.c3d')
    assert time.perf_counter() - start < 10.0
    assert read.notes[0] == ("structure check: field 'SESSION': 'SESSION': a description of 163"
                             ' characters (ezc3d 1.7 reads the length as negative)')
    assert read.notes[1].startswith('ezc3d: ')
    rec = load_recording(CORPUS / 'sample22' / 'BKINtechnologies.c3d')
    assert sorted(rec.markers) == ['Left_Hand', 'Right_Hand']


def test_isolated_parse_time_limit() -> None:
    path = CORPUS / 'sample01' / 'Eb015pi.c3d'
    with pytest.raises(FormatError, match=r'Eb015pi.c3d: ezc3d did not finish within 0.001 s$'):
        ezc3d_isolated(path, timeout_s=0.001)
    content = ezc3d_isolated(path)
    assert np.shape(content['data']['points']) == (4, 26, 450)


def test_truncated_files_refused_in_one_line(tmp_path: Path) -> None:
    """Cut in the middle of its data, every file of the corpus is refused: 'truncated'."""
    for name in sorted(EXPECTED):
        data = (CORPUS / name).read_bytes()
        cut = tmp_path / Path(name).name
        cut.write_bytes(data[:len(data) * 2 // 3])
        with pytest.raises(FormatError) as info:
            load_recording(cut)
        text = str(info.value)
        assert '\n' not in text and str(cut) in text and 'truncated' in text, text
