"""Force plates (knee_mocap.forceplate) on the real sample files of tests/data.

References: the c3d.org sample10 spreadsheet TYPE-4.XLS (its values are copied below with their
cells), sample10's TYPE-2/TYPE-4 file pairs, Vicon Plug-in Gait's own ground reaction outputs in
PiG_Motion3_FF.c3d, and statics of a plate carrying a known point load.
"""
from __future__ import annotations

from pathlib import Path

import ezc3d
import numpy as np
import pytest

from knee_mocap.errors import RecordingError
from knee_mocap.events import GaitEvent
from knee_mocap.forceplate import (DEFAULT_LOAD_THRESHOLD_N, POINT_RATE_METHODS, assign_feet,
                                   cop_and_free_moment, load_ground_reactions,
                                   resample_to_frames)
from knee_mocap.recording import load_recording

from conftest import DATA, PIG_WALK, STAIRS_C3D

SAMPLE10 = DATA / 'c3d-compat' / 'sample10'
SAMPLE15 = DATA / 'c3d-compat' / 'sample15'
G = 9.80665

# TYPE-4.XLS, sheet 'C3D Force plate calculations'.  ANALOG:SCALE (N6:N11 TYPE-2, O6:O11
# TYPE-4), OFFSET 2047 (E11), the CAL_MATRIX as printed (J15:O20: row = input channel Fx'..Mz',
# column = output Fx..Mz; output_k = sum_j CAL[j][k] * (raw_j - OFFSET) * SCALE_j).
XLS_SCALE_T2 = [-0.18657443471415314, -0.18800962267349278, -0.7313663022073267,
                -90.65745900428064, -90.38924166994843, -47.88646345523915]
XLS_SCALE_T4 = [-0.12220625473777029, -0.12220625473777029, -0.12213817246862357,
                -0.12220625473777029, -0.12220625473777029, -0.12220625473777029]
XLS_CAL = np.array([
    [1.5266450063015822, 0.013982190947398396, 0.045523380993902574, -4.284280896473809,
     -5.494209837393126, 2.856023631384376],
    [-0.00463659158593573, 1.5386099246767089, -0.018507568075506305, 17.159642092625756,
     5.6677722724416935, -9.638938673543954],
    [8.946314574005854e-05, -0.009134669468463993, 5.988163629657774, 13.232987154235488,
     13.250263487509809, -4.609498182596914],
    [-5.906512967829832e-06, 0.002290843828823343, -2.4035817111441236e-05, 741.8712922807069,
     -0.5393973154536502, -0.5972387648751485],
    [0.002252567400080173, -0.0011475099859239767, 6.895938481584756e-05, -1.682022549947898,
     739.6307731023362, 2.0416397080022737],
    [-0.001781885545658509, -0.004845060957261995, -0.0023419070348028362, -3.250343828837657,
     -0.593823662966123, 391.87916899830503]])
# rows 25, 27, 28, 32, 36, 38: unscaled analog values (B:G), TYPE-4 outputs (J:O), TYPE-2
# outputs (Q:V), forces N, moments N.mm, as the sheet shows them (4 decimals)
XLS_ROWS = [
    ([3000, 2047, 2047, 2047, 2047, 2047], [-177.797, -1.6284, -5.3018, 498.9583, 639.8697,
                                            -332.6198], [-177.8054, 0, 0, 0, 0, 0]),
    ([2047, 2047, 3000, 2047, 2047, 2047], [-0.0104, 1.0633, -697.0083, -1540.289, -1542.2999,
                                            536.5349], [0, 0, -696.9921, 0, 0, 0]),
    ([2047, 2047, 2047, 3000, 2047, 2047], [0.0007, -0.2668, 0.0028, -86400.2305, 62.8196,
                                            69.556], [0, 0, 0, -86396.5584, 0, 0]),
    ([2047, 3000, 3000, 2047, 2047, 2047], [0.5296, -178.1272, -694.8529, -3538.7448, -2202.3832,
                                            1659.1104], [0, -179.1732, -696.9921, 0, 0, 0]),
    ([3000, 2047, 3000, 2047, 3000, 2047], [-178.0697, -0.4315, -702.3181, -845.438, -87041.724,
                                            -33.8595], [-177.8054, 0, -696.9921, 0, -86140.9473,
                                                        0]),
    ([3000, 3000, 3000, 2047, 2047, 2047], [-177.2674, -179.7556, -700.1547, -3039.7865,
                                            -1562.5134, 1326.4905], [-177.8054, -179.1732,
                                                                     -696.9921, 0, 0, 0]),
]


def _spreadsheet_c3d(tmp_path: Path, plate_type: int) -> Path:
    """sample10's TYPE-<n>.C3D with the spreadsheet's inputs as its first analog samples, the
    spreadsheet's SCALE and CAL_MATRIX, ORIGIN 0 and corners along the lab axes (so the plate
    frame is the lab frame and the spreadsheet's outputs are what the loader must give)."""
    c = ezc3d.c3d(str(SAMPLE10 / f'TYPE-{plate_type}.C3D'))
    scale = np.array(XLS_SCALE_T4 if plate_type == 4 else XLS_SCALE_T2)
    a = np.zeros_like(c['data']['analogs'])
    for k, (raw, _, _) in enumerate(XLS_ROWS):
        a[0, :6, 2 * k] = (np.array(raw) - 2047.0) * scale  # every other sample: no runs
    c['data']['analogs'] = a
    c['parameters']['ANALOG']['SCALE']['value'] = scale
    fp = c['parameters']['FORCE_PLATFORM']
    fp['ORIGIN']['value'] = np.zeros((3, 1))
    fp['CORNERS']['value'] = np.array([[232.0, -232, -232, 232], [254, 254, -254, -254],
                                       [0, 0, 0, 0]])[:, :, None]
    fp['CAL_MATRIX']['value'] = XLS_CAL.T[:, :, None]  # ezc3d's (output, input) layout
    out = tmp_path / f'xls-type{plate_type}.c3d'
    c.write(str(out))
    return out


@pytest.mark.parametrize('plate_type', [2, 4])
def test_spreadsheet_type2_type4(tmp_path: Path, plate_type: int) -> None:
    """TYPE-4.XLS: the loader's forces within 0.01 N + 1e-5 relative, moments within 0.05 N.mm +
    1e-5 relative of the sheet (the sheet prints 4 decimals; the C3D stores float32)."""
    grf = load_ground_reactions(_spreadsheet_c3d(tmp_path, plate_type))
    (p,) = grf.plates
    sign = -1.0 if p.negated else 1.0  # the loader gives the reaction on the subject
    for k, (_, t4, t2) in enumerate(XLS_ROWS):
        want = np.array(t4 if plate_type == 4 else t2)
        f = sign * p.force_n[2 * k]
        m = sign * p.moment_nm[2 * k] * 1000.0  # N.mm as the sheet
        np.testing.assert_allclose(f, want[:3], rtol=1e-5, atol=0.01)
        np.testing.assert_allclose(m, want[3:], rtol=1e-5, atol=0.05)


def test_sample10_files_type2_vs_type4() -> None:
    """The same recording as TYPE-2 and TYPE-4 (Motion Analysis pair type-2a/type-4a, two plates):
    forces within 2 N (0.4 % of the 520-583 N peaks), COP RMS within 2 mm over the loaded
    samples: what the off-diagonal calibration terms explain (the sheet's 'Difference' columns
    are of that size)."""
    g2 = load_ground_reactions(SAMPLE10 / 'type-2a.c3d')
    g4 = load_ground_reactions(SAMPLE10 / 'type-4a.c3d')
    assert [p.plate_type for p in g2.plates] == [2, 2]
    assert [p.plate_type for p in g4.plates] == [4, 4]
    for p2, p4 in zip(g2.plates, g4.plates):
        both = p2.loaded & p4.loaded
        assert both.sum() > 400
        assert np.max(np.abs(p2.force_n[both] - p4.force_n[both])) < 2.0
        d = np.linalg.norm(p2.cop_m[both] - p4.cop_m[both], axis=1)
        assert np.sqrt(np.mean(d ** 2)) < 0.002
        assert np.nanmax(p4.vertical_n) > 500


def test_sample10_vicon_pair_scale_mismatch() -> None:
    """The Vicon pair TYPE-2.C3D / TYPE-4.C3D: the vertical forces agree within 10 N (2.6 % of
    the 390 N peak), but TYPE-2.C3D's ANALOG:SCALE for the moments is 0.74-0.82 of TYPE-4's
    gain (SCALE x CAL diagonal), so their moments and COP differ by up to 25 mm: a property of
    the files, not of the arithmetic (checked on the spreadsheet above)."""
    g2 = load_ground_reactions(SAMPLE10 / 'TYPE-2.C3D')
    g4 = load_ground_reactions(SAMPLE10 / 'TYPE-4.C3D')
    p2, p4 = g2.plates[0], g4.plates[0]
    both = p2.loaded & p4.loaded
    assert both.sum() > 700
    assert np.max(np.abs(p2.vertical_n[both] - p4.vertical_n[both])) < 10.0
    s2 = np.asarray(ezc3d.c3d(str(SAMPLE10 / 'TYPE-2.C3D'))['parameters']['ANALOG']['SCALE']
                    ['value'])
    c4 = ezc3d.c3d(str(SAMPLE10 / 'TYPE-4.C3D'))
    s4 = np.asarray(c4['parameters']['ANALOG']['SCALE']['value'])
    diag = np.diag(np.asarray(c4['parameters']['FORCE_PLATFORM']['CAL_MATRIX']['value'])[:, :, 0])
    ratio = s2 / (s4 * diag)
    assert np.all((ratio[3:] > 0.74) & (ratio[3:] < 0.83))


EZC3D_REFERENCE = [PIG_WALK, STAIRS_C3D, SAMPLE10 / 'TYPE-2.C3D', SAMPLE10 / 'TYPE-4.C3D',
                   SAMPLE10 / 'type-2a.c3d', SAMPLE10 / 'type-4a.c3d']


@pytest.mark.parametrize('path', EZC3D_REFERENCE, ids=lambda p: p.name)
def test_type2_type4_wrench_equals_ezc3d(path: Path) -> None:
    """ezc3d stays the reference for the TYPE 2/4 arithmetic the loader vectorises: force,
    moment about the surface centre and, where loaded, COP and free moment equal ezc3d's own
    ``extract_forceplat_data=True`` output within 1e-6 of each quantity's peak (measured: below
    1e-14) at every valid sample, on every plate."""
    from knee_mocap.readers.base import length_scale

    grf = load_ground_reactions(path)
    c = ezc3d.c3d(str(path), extract_forceplat_data=True)
    units = str(c['parameters']['POINT']['UNITS']['value'][0]).strip()
    length = length_scale(units or 'mm', path, 'POINT:UNITS')
    ez_plates = c['data']['platform']
    assert len(grf.plates) == len(ez_plates) >= 1
    assert {p.plate_type for p in grf.plates} <= {2, 4}
    for p, ez in zip(grf.plates, ez_plates):
        sign = -1.0 if p.negated else 1.0  # the loader gives the reaction on the subject
        ok, loaded = p.valid, p.loaded
        assert ok.sum() > 0.99 * p.n_samples and loaded.sum() > 400
        for ours, theirs, where in (
                (p.force_n, sign * np.asarray(ez['force']).T, ok),
                (p.moment_nm, sign * length * np.asarray(ez['moment']).T, ok),
                (p.cop_m, length * np.asarray(ez['center_of_pressure']).T, loaded),
                (p.free_moment_nm, sign * length * np.asarray(ez['Tz']).T, loaded)):
            peak = float(np.max(np.abs(theirs[where])))
            np.testing.assert_allclose(ours[where], theirs[where], rtol=1e-6, atol=1e-6 * peak)


def test_cal_matrix_larger_than_6x6(tmp_path: Path) -> None:
    """A TYPE-4 CAL_MATRIX stored as (8, 8, plates) (a file whose other plates have 8
    channels): its [:6, :6] block calibrates the plate, as the 6x6 file gives.  ezc3d 1.7 reads
    it with a stride of 6 and so mixes the rows (the one place the loader departs from it)."""
    c = ezc3d.c3d(str(SAMPLE10 / 'TYPE-4.C3D'))
    cal = np.asarray(c['parameters']['FORCE_PLATFORM']['CAL_MATRIX']['value'])
    big = np.full((8, 8, 1), 0.5)
    big[:6, :6] = cal
    c['parameters']['FORCE_PLATFORM']['CAL_MATRIX']['value'] = big
    out = tmp_path / 'cal8.c3d'
    c.write(str(out))
    (p,) = load_ground_reactions(out).plates
    (ref,) = load_ground_reactions(SAMPLE10 / 'TYPE-4.C3D').plates
    assert np.array_equal(p.valid, ref.valid) and p.valid.sum() > 3000
    np.testing.assert_array_equal(p.force_n[p.valid], ref.force_n[ref.valid])
    np.testing.assert_array_equal(p.moment_nm[p.valid], ref.moment_nm[ref.valid])


def test_pig_walk_grf_vs_vicon() -> None:
    """Per-foot GRF at 100 Hz against Vicon's L/RGroundReactionForce (N/kg, force on the subject,
    lab frame; POINT:FORCE_UNITS says N but the values are per kg of the 74 kg Bodymass).
    RMSE of the force vector over the frames both give, in % of body weight:
    'centred' < 0.001 (measured 4e-6: Plug-in Gait averages the 11 samples centred on each
    frame), 'decimate' < 0.5 (measured 0.26 left, 0.38 right), 'mean' > 2 (measured 3.0 / 3.3:
    the frame's 10 samples lag by half a frame)."""
    rec = load_recording(PIG_WALK)
    mass = rec.subject['Bodymass']
    grf = load_ground_reactions(rec)
    assert [p.plate_type for p in grf.plates] == [2, 2, 2]
    assert grf.rate_hz == 1000.0 and grf.ratio == 10
    limits = {'centred': (0.0, 0.001), 'decimate': (0.0, 0.5), 'mean': (2.0, 4.0)}
    for method in POINT_RATE_METHODS:
        feet = assign_feet(rec, grf, method=method)
        assert [(c.plate, c.side) for c in feet.contacts] == [(1, 'left'), (2, 'right'),
                                                              (3, 'left')]
        assert feet.exclusions == []
        for side in ('left', 'right'):
            vicon = rec.model_outputs[side[0].upper() + 'GroundReactionForce'] * mass
            ok = np.all(np.isfinite(vicon), axis=1)
            ours = feet[side].force_n
            both = ok & feet[side].in_stance
            assert both.sum() >= 0.95 * ok.sum()  # ours is undefined below 20 N only
            err = np.linalg.norm(ours[both] - vicon[both], axis=1)
            rmse_bw = 100 * np.sqrt(np.mean(err ** 2)) / (mass * G)
            lo, hi = limits[method]
            assert lo <= rmse_bw < hi, (method, side, rmse_bw)


def test_pig_walk_cop_and_events() -> None:
    """COP under the stance foot (between heel and toe markers, within 3 cm of that segment at
    mid-stance), on the plate, free moment vertical; force events within 30 ms of the file's."""
    rec = load_recording(PIG_WALK)
    feet = assign_feet(rec)
    for c in feet.contacts:
        s = feet[c.side]
        mid = (c.start + c.stop) // 2
        p = 'L' if c.side == 'left' else 'R'
        hee, toe = rec.markers[p + 'HEE'][mid], rec.markers[p + 'TOE'][mid]
        cop = s.cop_m[mid]
        u = (toe - hee)[:2] / np.linalg.norm((toe - hee)[:2])
        along = float((cop - hee)[:2] @ u)
        across = abs(float((cop - hee)[0] * u[1] - (cop - hee)[1] * u[0]))
        assert 0 < along < np.linalg.norm((toe - hee)[:2]) and across < 0.03
        assert abs(cop[2]) < 1e-3
        fm = s.free_moment_nm[c.start:c.stop]
        assert np.all(np.abs(fm[:, :2]) < 1e-9) and np.nanmax(np.abs(fm[:, 2])) < 20
    assert all(e.source == 'force' for e in feet.events)
    assert len(feet.events) == 6
    for e in feet.events:
        ref = [f for f in rec.events if f.side == e.side and f.event == e.event]
        assert min(abs(f.t - e.t) for f in ref) < 0.03, e


def test_point_load_statics(tmp_path: Path) -> None:
    """A plate of PiG_Motion3_FF.c3d given the channels of a known load (700 N up, 60 N and -40 N
    horizontal, 3 N.m free moment, at a known point of the surface): the loader returns that
    force within 1e-3 N, that COP within 0.1 mm and that free moment within 1e-3 N.m at every
    sample, at the analog rate and at the point rate with every method."""
    c = ezc3d.c3d(str(PIG_WALK))
    fp = c['parameters']['FORCE_PLATFORM']
    corners = np.asarray(fp['CORNERS']['value'], dtype=float)[:, :, 0].T  # (4, 3) mm
    origin = np.asarray(fp['ORIGIN']['value'], dtype=float)[:, 0]
    x = corners[0] - corners[1]
    y = corners[0] - corners[3]
    z = np.cross(x, y)
    y = np.cross(z, x)
    rot = np.stack([v / np.linalg.norm(v) for v in (x, y, z)], axis=1)
    centre = corners.mean(axis=0)
    o = -origin if origin[2] > 0 else origin  # C3D: from the sensor origin to the surface centre
    f_lab = np.array([60.0, -40.0, 700.0])
    cop_lab = centre + np.array([55.0, -120.0, 0.0])  # mm
    t_lab = np.array([0.0, 0.0, 3000.0])  # N.mm
    f_ch = rot.T @ f_lab
    p = rot.T @ (cop_lab - centre)
    m_ch = np.cross(p + o, f_ch) + rot.T @ t_lab  # about the sensor origin, plate axes
    a = np.asarray(c['data']['analogs']).copy()
    ch = np.asarray(fp['CHANNEL']['value'])[:, 0] - 1
    a[0, ch[:3], :] = f_ch[:, None]
    a[0, ch[3:6], :] = m_ch[:, None]
    c['data']['analogs'] = a
    out = tmp_path / 'point_load.c3d'
    c.write(str(out))
    grf = load_ground_reactions(out)
    for g in [grf] + [grf.to_point_rate(m) for m in POINT_RATE_METHODS]:
        pl = g.plates[0]
        assert pl.loaded.all() and pl.valid.all()
        np.testing.assert_allclose(pl.force_n, np.broadcast_to(f_lab, pl.force_n.shape),
                                   atol=1e-3)
        np.testing.assert_allclose(pl.cop_m, np.broadcast_to(cop_lab * 1e-3, pl.cop_m.shape),
                                   atol=1e-4)
        np.testing.assert_allclose(pl.free_moment_nm,
                                   np.broadcast_to(t_lab * 1e-3, pl.free_moment_nm.shape),
                                   atol=1e-3)


def test_cop_formula_and_threshold() -> None:
    """r = n x M / (n.F): a 500 N load at (0.1, -0.2) with 2 N.m free moment; below the
    threshold the COP is NaN."""
    f = np.array([[10.0, 5.0, 500.0], [0.0, 0.0, DEFAULT_LOAD_THRESHOLD_N - 1]])
    r = np.array([0.1, -0.2, 0.0])
    m = np.cross(r, f) + np.array([0.0, 0.0, 2.0])
    cop, free, loaded = cop_and_free_moment(f, m, np.zeros(3), np.array([0.0, 0.0, 1.0]))
    np.testing.assert_allclose(cop[0], r, atol=1e-12)
    np.testing.assert_allclose(free[0], [0, 0, 2.0], atol=1e-12)
    assert loaded.tolist() == [True, False] and np.isnan(cop[1]).all()


def test_resample_methods() -> None:
    """decimate: sample i*ratio; mean: the frame's ratio samples; centred: i*ratio +- ratio//2
    (cut at the ends)."""
    x = np.arange(40, dtype=float)[:, None]
    assert resample_to_frames(x, 10, 4, 'decimate')[:, 0].tolist() == [0, 10, 20, 30]
    assert resample_to_frames(x, 10, 4, 'mean')[:, 0].tolist() == [4.5, 14.5, 24.5, 34.5]
    assert resample_to_frames(x, 10, 4, 'centred')[:, 0].tolist() == [2.5, 10, 20, 30]
    with pytest.raises(ValueError, match='not one of'):
        resample_to_frames(x, 10, 4, 'nearest')


def test_lowpass_option() -> None:
    """cutoff_hz low-passes force and moment (zero phase) before resampling: a 20 Hz cut-off
    keeps the stance peaks within 3 % and removes the 1 kHz sample-to-sample noise."""
    grf = load_ground_reactions(PIG_WALK)
    raw = grf.to_point_rate('decimate')
    filt = grf.to_point_rate('decimate', cutoff_hz=20.0)
    for a, b in zip(raw.plates, filt.plates):
        assert abs(np.nanmax(b.vertical_n) / np.nanmax(a.vertical_n) - 1) < 0.03
    with pytest.raises(ValueError, match='cutoff'):
        grf.to_point_rate('decimate', cutoff_hz=600.0)


def test_sample15_peak_type3() -> None:
    """Peak Motus TYPE-3 plates (sample15): the file gives the force ON the plate (negated to the
    reaction), and ORIGIN has no sensor offsets, so there is no COP: force only, said in notes;
    a stance there is excluded from the per-foot output."""
    for name in ('FP1.C3D', 'FP2.C3D'):
        grf = load_ground_reactions(SAMPLE15 / name)
        (p,) = grf.plates
        assert p.plate_type == 3 and p.negated and not p.has_cop
        assert np.nanmax(p.vertical_n) > 280 and np.isnan(p.cop_m).all()
        assert any('no COP' in n for n in grf.notes)


def test_no_force_plates(tmp_path: Path) -> None:
    """A TRC or a C3D without plates: an empty result with 'no force plates in FILE'."""
    from knee_mocap.readers.trc import write_trc

    rec = load_recording(PIG_WALK)
    trc = write_trc(tmp_path / 'w.trc', {m: rec.markers[m] for m in ('LHEE', 'LTOE')},
                    rec.rate_hz) or tmp_path / 'w.trc'
    for path in (Path(trc), DATA / 'c3d-compat' / 'sample20' / 'phasespace_sample.c3d'):
        grf = load_ground_reactions(path)
        assert grf.empty and grf.message == f'no force plates in {path}'
    feet = assign_feet(load_recording(tmp_path / 'w.trc'))
    assert feet.message and not feet['left'].in_stance.any()


def test_gait_event_source() -> None:
    assert GaitEvent('left', 'heel_strike', 1.0).source is None
    assert GaitEvent('left', 'heel_strike', 1.0, 'force').as_dict() == {
        'side': 'left', 'event': 'heel_strike', 't': 1.0}
    with pytest.raises(ValueError, match='source'):
        GaitEvent('left', 'heel_strike', 1.0, 'guess')
    assert {e.source for e in load_recording(PIG_WALK).events} == {'file'}


def c3d_param(data: bytes, group: str, name: str) -> tuple[int, int, list[int]]:
    """(byte offset of the values, data type, dimensions) of GROUP:NAME in an Intel C3D."""
    import struct

    start = (data[0] - 1) * 512
    pos = start + 4
    groups: dict[int, str] = {}
    found: dict[tuple[int, str], tuple[int, int, list[int]]] = {}
    while True:
        n = abs(struct.unpack('b', data[pos:pos + 1])[0])
        gid = struct.unpack('b', data[pos + 1:pos + 2])[0]
        if n == 0 or gid == 0:
            break
        label = data[pos + 2:pos + 2 + n].decode().upper()
        off = struct.unpack('<h', data[pos + 2 + n:pos + 4 + n])[0]
        body = pos + 4 + n
        if gid < 0:
            groups[-gid] = label
        else:
            typ = struct.unpack('b', data[body:body + 1])[0]
            dims = list(data[body + 2:body + 2 + data[body + 1]])
            found[(gid, label)] = (body + 2 + len(dims), typ, dims)
        if off == 0:
            break
        pos = pos + 2 + n + off
    for (gid, label), val in found.items():
        if label == name and groups.get(gid) == group:
            return val
    raise KeyError(f'{group}:{name}')


def test_non_integer_rate_ratio(tmp_path: Path) -> None:
    """ANALOG:RATE 1050 Hz with 100 Hz points: a one-line error naming the field."""
    import struct

    data = bytearray(PIG_WALK.read_bytes())
    at, typ, _ = c3d_param(bytes(data), 'ANALOG', 'RATE')
    assert typ == 4
    data[at:at + 4] = struct.pack('<f', 1050.0)
    out = tmp_path / 'rate.c3d'
    out.write_bytes(bytes(data))
    with pytest.raises(RecordingError, match='not an integer multiple') as err:
        load_ground_reactions(out)
    assert "field 'ANALOG:RATE'" in str(err.value) and '\n' not in str(err.value)


def nexus_csv_with_devices(tmp_path: Path, all_markers: bool = False) -> Path:
    """PiG_Motion3_FF's markers and its 3 plates as a Nexus CSV export: a 'Devices' section with
    '<plate> - Force' (Fx Fy Fz N), '- Moment' (N.mm), '- CoP' (Cx Cy Cz mm) at 1 kHz, written as
    the force ON the plate (the sign Nexus exports), COP blank where unloaded; ``all_markers``:
    every marker of the C3D (for kinetics), else the pelvis and feet only."""
    from knee_mocap.readers.nexus_csv import write_nexus_csv

    rec = load_recording(PIG_WALK)
    grf = load_ground_reactions(rec)
    names = list(rec.markers) if all_markers else ['LASI', 'RASI', 'LPSI', 'RPSI', 'LHEE', 'LTOE',
                                                    'RHEE', 'RTOE', 'LANK', 'RANK']
    markers = {m: rec.markers[m] for m in names}
    traj = tmp_path / 'traj.csv'
    write_nexus_csv(traj, markers, rec.rate_hz, first_frame=rec.first_frame)
    names = [f'Imported AMTI OR6 Series Force Plate #{p.number}' for p in grf.plates]
    width = 2 + 9 * len(names)
    lines = ['Devices' + ',' * (width - 1), '1000' + ',' * (width - 1),
             ',,' + ','.join(f'{n} - Force,,,{n} - Moment,,,{n} - CoP,,' for n in names),
             'Frame,Sub Frame,' + ','.join('Fx,Fy,Fz,Mx,My,Mz,Cx,Cy,Cz' for _ in names),
             ',,' + ','.join('N,N,N,N.mm,N.mm,N.mm,mm,mm,mm' for _ in names)]
    n = grf.plates[0].n_samples
    for i in range(n):
        cells = [str(rec.first_frame + i // 10), str(i % 10)]
        for p in grf.plates:
            f = np.nan_to_num(-p.force_n[i])
            cop = p.cop_m[i] * 1000.0
            cells += [f'{v:.4f}' for v in f] + ['0', '0', '0']
            cells += ['' if not np.isfinite(v) else f'{v:.4f}' for v in cop]
        lines.append(','.join(cells))
    lines.append(',' * (width - 1))
    out = tmp_path / 'nexus_devices.csv'
    out.write_text('\n'.join(lines) + '\n' + traj.read_text(), encoding='utf-8')
    return out


def test_nexus_csv_devices(tmp_path: Path) -> None:
    """Nexus CSV force plates: the sign is turned to the reaction, feet assigned by the COP under
    the heel-toe line (no outline in the file), per-foot force equal to the C3D path within 0.01 N
    and COP within 0.1 mm; free moment undefined (NaN) as the file gives no moment point."""
    path = nexus_csv_with_devices(tmp_path)
    rec = load_recording(path)
    grf = load_ground_reactions(rec)
    assert grf.source == 'nexus_csv' and len(grf.plates) == 3
    assert all(p.negated and p.geometry is None for p in grf.plates)
    feet = assign_feet(rec, grf, method='centred')
    ref = assign_feet(load_recording(PIG_WALK), method='centred')
    assert [(c.plate, c.side) for c in feet.contacts] == [(1, 'left'), (2, 'right'), (3, 'left')]
    for side in ('left', 'right'):
        a, b = feet[side], ref[side]
        assert np.array_equal(a.in_stance, b.in_stance)
        st = a.in_stance
        np.testing.assert_allclose(a.force_n[st], b.force_n[st], atol=0.01)
        # the COP: where no centred-window sample is under the threshold (the CSV has no COP
        # there, so those samples' moments are missing; at the contact's first/last frames)
        firm = st & (b.force_n[:, 2] > 100.0)
        np.testing.assert_allclose(a.cop_m[firm], b.cop_m[firm], atol=1e-4)
        assert np.isnan(a.free_moment_nm[st]).all()
    assert len(feet.events) == 6


def test_opensim_mot() -> None:
    """grf_walk.mot (Rajagopal): two loads named by side (ground_force_r_*, ground_force_l_*),
    2 kHz, y up; with the walk's TRC (100 Hz) the sides come from the file; COP = the file's p
    within 1e-9 m where loaded, free moment = its vertical torque."""
    from knee_mocap.forceplate import load_mot_plates

    mot = DATA / 'opensim-rajagopal-walk' / 'ExpData' / 'grf_walk.mot'
    grf = load_mot_plates(mot)
    assert grf.up_axis == 1 and abs(grf.rate_hz - 2000.0) < 1e-6
    assert [p.side for p in grf.plates] == ['right', 'left']
    raw = np.loadtxt(mot, skiprows=7)
    pr = grf.plates[0]
    ld = pr.loaded
    np.testing.assert_allclose(pr.cop_m[ld], raw[ld, 4:7], atol=1e-9)
    np.testing.assert_allclose(pr.free_moment_nm[ld, 1], raw[ld, 8], atol=1e-9)
    np.testing.assert_allclose(pr.force_n[ld], raw[ld, 1:4], atol=1e-9)
    rec = load_recording(DATA / 'opensim-rajagopal-walk' / 'ExpData' / 'motion_capture_walk.trc')
    grf.point_rate_hz = rec.rate_hz
    feet = assign_feet(rec, grf)
    assert {c.reason for c in feet.contacts} == {'file'}
    assert feet['right'].in_stance.sum() > 100 and feet['left'].in_stance.any()
    assert np.nanmax(feet['right'].force_n[:, 1]) > 900


def test_stairs_excluded_not_used() -> None:
    """Movement_trial.c3d (stair descent, 4 plates on 0.23 m treads): a heel or toe over a
    tread's edge is high above the tread below and bears no load, so plates 3 and 4 carry one
    foot each; on plate 1 (the floor) the foot is partly on the floor beside the plate, and
    plate 2 is used or left out depending on the resampling (COP samples outside its outline
    at the point rate with 'centred').  Whatever is left out is reported."""
    rec = load_recording(STAIRS_C3D)
    feet = assign_feet(rec)
    stances = [e for e in feet.exclusions if 'only' not in e.reason]  # not brief touches
    assert 1 in {e.plate for e in stances} and {e.plate for e in stances} <= {1, 2}
    assert {(c.plate, c.side) for c in feet.contacts if c.side} >= {(3, 'left'), (4, 'right')}
    for e in feet.exclusions:
        assert e.frame is not None and e.reason and '\n' not in e.message()
    for e in stances:
        side = (e.side,) if e.side else ('left', 'right')
        for s in side:
            assert feet[s].excluded[e.start:e.stop].all()
            assert not feet[s].in_stance[e.start:e.stop].any()
            assert np.isnan(feet[s].force_n[e.start:e.stop]).all()


def _pig_with(tmp_path: Path, edit) -> Path:
    c = ezc3d.c3d(str(PIG_WALK))
    edit(c)
    out = tmp_path / 'edited.c3d'
    c.write(str(out))
    return out


def test_saturated_channel_reported(tmp_path: Path) -> None:
    """Plate 2's Fz clipped flat at its extreme for 40 ms of the right stance: reported with the
    plate and channel, that stance left out (NaN), the other plates used."""
    def clip(c):
        a = np.asarray(c['data']['analogs']).copy()
        fz = a[0, 8]  # Fz2
        lo = np.min(fz)
        k = int(np.argmin(fz))
        a[0, 8, k - 20:k + 20] = lo
        c['data']['analogs'] = a
    rec = load_recording(PIG_WALK)
    grf = load_ground_reactions(_pig_with(tmp_path, clip))
    assert any(i.plate == 2 and 'channel 9 saturated' in i.reason for i in grf.issues)
    feet = assign_feet(rec, grf)
    ex = [e for e in feet.exclusions if e.plate == 2]
    assert ex and 'saturated' in ex[0].reason
    assert not feet['right'].in_stance.any() and feet['right'].excluded.any()
    assert feet['left'].in_stance.sum() > 120


def test_nan_samples_and_singular_calibration(tmp_path: Path) -> None:
    """NaN analog samples on a plate: that stance is left out with 'not finite'; a TYPE-4 plate
    with an all-zero CAL_MATRIX: reported as singular, never a load of zero."""
    def nan(c):
        a = np.asarray(c['data']['analogs']).copy()
        a[0, 2, 900:905] = np.nan  # Fz1 during the first left stance
        c['data']['analogs'] = a
    rec = load_recording(PIG_WALK)
    feet = assign_feet(rec, load_ground_reactions(_pig_with(tmp_path, nan)))
    assert [e.plate for e in feet.exclusions] == [1]
    assert 'not finite' in feet.exclusions[0].reason
    c = ezc3d.c3d(str(SAMPLE10 / 'TYPE-4.C3D'))
    c['parameters']['FORCE_PLATFORM']['CAL_MATRIX']['value'] = np.zeros((6, 6, 1))
    out = tmp_path / 'zero_cal.c3d'
    c.write(str(out))
    grf = load_ground_reactions(out)
    assert any('singular' in i.reason for i in grf.issues)
    assert not grf.plates[0].valid.any() and np.isnan(grf.plates[0].force_n).all()


def test_cop_outside_plate_reported(tmp_path: Path) -> None:
    """Plate 1's moment channels 5 times too large (a wrong ANALOG:SCALE): the COP falls off the
    plate: reported with plate and frame, that stance left out."""
    def scale(c):
        a = np.asarray(c['data']['analogs']).copy()
        a[0, 3:5] *= 5.0  # Mx1, My1
        c['data']['analogs'] = a
    grf = load_ground_reactions(_pig_with(tmp_path, scale))
    (iss,) = [i for i in grf.issues if i.plate == 1]
    assert 'COP outside' in iss.reason and iss.frame is not None
    feet = assign_feet(load_recording(PIG_WALK), grf)
    assert [(e.plate, e.side) for e in feet.exclusions] == [(1, 'left')]
