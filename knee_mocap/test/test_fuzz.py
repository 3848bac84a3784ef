"""Fuzz: >= 200 mutated copies of the sample recordings (truncations, byte flips, NaN/blank
fields, shuffled lines).  Loading (and computing angles from) each must either work or raise one
of the documented error types with a one-line message - no other exception, no hang."""
from __future__ import annotations

import random
from pathlib import Path

import numpy as np
import pytest
import scipy.io as sio

from knee_mocap.angles import compute_knee_angles
from knee_mocap.errors import ConfigError, RecordingError, SubjectError
from knee_mocap.readers.nexus_csv import write_nexus_csv
from knee_mocap.readers.trc import write_trc
from knee_mocap.recording import load_recording

from conftest import PIG_WALK, STAIRS_CSV

DOCUMENTED = (RecordingError, SubjectError, ConfigError, OSError)
LEG = ('LASI', 'RASI', 'LPSI', 'RPSI', 'LTHI', 'LKNE', 'LTIB', 'LANK', 'LHEE', 'LTOE',
       'RTHI', 'RKNE', 'RTIB', 'RANK', 'RHEE', 'RTOE')
MUTATIONS = ('truncate', 'flip', 'fields', 'shuffle')


@pytest.fixture(scope='module')
def samples(tmp_path_factory) -> dict[str, bytes]:
    d = tmp_path_factory.mktemp('samples')
    walk = load_recording(PIG_WALK)
    # keep the generated samples short so that 200+ loads stay fast on a shared machine
    short = {m: walk.markers[m][:120] for m in LEG}
    write_trc(d / 'w.trc', short, walk.rate_hz, first_frame=walk.first_frame)
    write_nexus_csv(d / 'w.csv', short, walk.rate_hz, first_frame=walk.first_frame,
                    model_outputs={'LKneeAngles': walk.model_outputs['LKneeAnglesV'][:120]})
    sio.savemat(d / 'w.mat', {'trial': {'Labels': np.array(LEG, dtype=object),
                                        'Data': np.stack([short[m] * 1000 for m in LEG], axis=1),
                                        'Rate': 100.0}})
    return {'c3d': PIG_WALK.read_bytes(), 'trc': (d / 'w.trc').read_bytes(),
            'csv': (d / 'w.csv').read_bytes(), 'mat': (d / 'w.mat').read_bytes(),
            'nexus': STAIRS_CSV.read_bytes()[:200_000]}


def mutate(data: bytes, kind: str, rng: random.Random, text: bool) -> bytes:
    if kind == 'truncate':
        return data[: rng.randrange(0, len(data))]
    if kind == 'flip':
        buf = bytearray(data)
        # flips concentrated in the header/parameter region for binary files, anywhere for text
        region = min(len(buf), 4096) if not text and rng.random() < 0.7 else len(buf)
        for _ in range(rng.randint(1, 20)):
            i = rng.randrange(region)
            buf[i] = rng.randrange(256) if rng.random() < 0.5 else buf[i] ^ (1 << rng.randrange(8))
        return bytes(buf)
    if kind == 'fields' and text:
        sep = b'\t' if b'\t' in data[:300] else b','
        lines = data.split(b'\n')
        for _ in range(rng.randint(1, 15)):
            li = rng.randrange(len(lines))
            cells = lines[li].split(sep)
            ci = rng.randrange(len(cells))
            cells[ci] = rng.choice([b'', b'NaN', b'nan', b'-inf', b'1e999', b'x', b'0', b'  '])
            lines[li] = sep.join(cells)
        return b'\n'.join(lines)
    if kind == 'shuffle' and text:
        lines = data.split(b'\n')
        k = rng.randint(2, 6)
        idx = [rng.randrange(len(lines)) for _ in range(k)]
        vals = [lines[i] for i in idx]
        rng.shuffle(vals)
        for i, v in zip(idx, vals):
            lines[i] = v
        return b'\n'.join(lines)
    # binary formats: 'fields' -> overwrite a run of bytes with NaN float patterns,
    # 'shuffle' -> swap two 512-byte blocks
    buf = bytearray(data)
    if kind == 'fields':
        nan = np.array([np.nan], dtype='<f4').tobytes()
        start = rng.randrange(max(1, len(buf) - 400))
        for j in range(start, min(len(buf) - 4, start + 400), 4):
            buf[j:j + 4] = nan
        return bytes(buf)
    nblk = len(buf) // 512
    a, b = rng.randrange(nblk), rng.randrange(nblk)
    buf[a * 512:(a + 1) * 512], buf[b * 512:(b + 1) * 512] = (buf[b * 512:(b + 1) * 512],
                                                               buf[a * 512:(a + 1) * 512])
    return bytes(buf)


#: seeds per (format, mutation): 14 for the four generated samples, 13 for the real Nexus export
CASES = [(fmt, kind, seed) for fmt in ('c3d', 'trc', 'csv', 'mat', 'nexus')
         for kind in MUTATIONS for seed in range(13 if fmt == 'nexus' else 14)]


def test_case_count() -> None:
    assert len(CASES) >= 200


@pytest.mark.timeout(20)
@pytest.mark.parametrize('fmt,kind,seed', CASES)
def test_mutated_file(tmp_path: Path, samples: dict[str, bytes], fmt: str, kind: str,
                      seed: int) -> None:
    rng = random.Random(f'{fmt}-{kind}-{seed}')
    text = fmt in ('trc', 'csv', 'nexus')
    data = mutate(samples[fmt], kind, rng, text)
    ext = {'nexus': 'csv'}.get(fmt, fmt)
    path = tmp_path / f'mutant.{ext}'
    path.write_bytes(data)
    try:
        rec = load_recording(path)
        if len(rec.markers):
            for method in ('pig', 'three_point'):
                try:
                    ka = compute_knee_angles(rec, method)
                except DOCUMENTED as exc:
                    assert '\n' not in str(exc) and str(exc)
                    continue
                for side in ka.sides:
                    assert ka.flexion_rad[side].shape == rec.time_s.shape
    except DOCUMENTED as exc:
        msg = str(exc)
        assert msg and '\n' not in msg, repr(msg)
        if not isinstance(exc, OSError):
            assert 'mutant' in msg  # the message names the file


# ----------------------------------------------------------------------------- force plates
#: (group, parameter) pairs whose values the force-plate fuzz overwrites in PiG_Motion3_FF.c3d
FP_PARAMS = [('FORCE_PLATFORM', n) for n in ('USED', 'TYPE', 'CHANNEL', 'CORNERS', 'ORIGIN',
                                             'ZERO')] + \
    [('ANALOG', n) for n in ('SCALE', 'OFFSET', 'GEN_SCALE', 'RATE', 'USED')] + [('POINT', 'RATE')]
FP_VALUES_INT = [0, -1, 1, 2, 3, 4, 5, 7, 21, 99, 255, 32767, -32768]
FP_VALUES_FLOAT = [0.0, -0.0, 1e-30, -1e30, 1e30, float('nan'), float('inf'), -float('inf'), 1.0,
                   1050.0, -500.0]


def mutate_force_plates(data: bytes, rng: random.Random) -> bytes:
    """Overwrite 1-3 values of force-plate / analog parameters, or a run of analog samples."""
    import struct

    from test_forceplate import c3d_param

    buf = bytearray(data)
    if rng.random() < 0.3:  # analog samples: NaN/inf/extreme float runs in the data section
        start = (struct.unpack('<H', data[16:18])[0] - 1) * 512
        at = rng.randrange(start, len(buf) - 400)
        val = struct.pack('<f', rng.choice([float('nan'), float('inf'), 3e38, -3e38, 0.0]))
        for j in range(at - at % 4, at - at % 4 + 4 * rng.randint(1, 100), 4):
            buf[j:j + 4] = val
        return bytes(buf)
    for _ in range(rng.randint(1, 3)):
        group, name = rng.choice(FP_PARAMS)
        try:
            at, typ, dims = c3d_param(bytes(buf), group, name)
        except KeyError:
            continue
        count = 1
        for d in dims:
            count *= d
        if count == 0:
            continue
        k = rng.randrange(count)
        if typ == 4:
            buf[at + 4 * k:at + 4 * k + 4] = struct.pack('<f', rng.choice(FP_VALUES_FLOAT))
        elif typ == 2:
            buf[at + 2 * k:at + 2 * k + 2] = struct.pack('<h', rng.choice(FP_VALUES_INT))
        elif typ == 1:
            buf[at + k] = rng.choice(FP_VALUES_INT) & 0xFF
    return bytes(buf)


@pytest.mark.timeout(30)
@pytest.mark.parametrize('seed', range(40))
def test_mutated_force_plates(tmp_path: Path, samples: dict[str, bytes], seed: int) -> None:
    """Damaged FORCE_PLATFORM / ANALOG parameters or analog samples: the force-plate loader and
    the per-foot assignment give a result (possibly with exclusions) or a one-line documented
    error naming the file; never another exception, never a non-finite load used in stance."""
    from knee_mocap.forceplate import assign_feet, load_ground_reactions

    rng = random.Random(f'forceplate-{seed}')
    path = tmp_path / 'mutant.c3d'
    path.write_bytes(mutate_force_plates(samples['c3d'], rng))
    try:
        grf = load_ground_reactions(path)
        rec = load_recording(path)
        feet = assign_feet(rec, grf)
        for side in ('left', 'right'):
            s = feet[side]
            assert np.all(np.isfinite(s.force_n[s.in_stance]))
            assert not np.any(s.in_stance & s.excluded)
        for e in feet.exclusions + grf.issues:
            assert '\n' not in e.message()
    except DOCUMENTED as exc:
        msg = str(exc)
        assert msg and '\n' not in msg, repr(msg)
        if not isinstance(exc, OSError):
            assert 'mutant' in msg
