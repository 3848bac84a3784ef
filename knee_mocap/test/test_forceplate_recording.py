"""Force plates from a loaded Recording (its analog channels and the file's parameter section)
equal those from a fresh ezc3d read of the file, bit for bit, on every sample file with plates
that both read; where only knee_mocap's own reader reads the file (MIPS/SGI), they equal the
same recording written for an Intel processor."""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from knee_mocap.forceplate import _recorded_analogs, load_ground_reactions
from knee_mocap.recording import load_recording

from conftest import DATA, PIG_WALK, STAIRS_C3D

COMPAT = DATA / 'c3d-compat'
#: sample files with force plates that ezc3d reads; in the stairs trial (duplicate analog
#: labels) and sample24 (eight channels without a label) the Recording does not hold every
#: channel under its own name, so the loader reads the file again
REREAD = {STAIRS_C3D, COMPAT / 'sample24/MotionMonitorC3D.c3d'}
FILES = [PIG_WALK, STAIRS_C3D] + [COMPAT / f for f in (
    'sample01/Eb015pi.c3d', 'sample01/Eb015vr.c3d', 'sample02/DEC_INT.C3D',
    'sample02/pc_real.c3d', 'sample08/TESTAPI.c3d', 'sample09/PlugInC3D.c3d',
    'sample10/TYPE-2.C3D', 'sample10/TYPE-4.C3D', 'sample10/type-4a.c3d', 'sample15/FP1.C3D',
    'sample21/sample21.c3d', 'sample24/MotionMonitorC3D.c3d')]


def assert_same(a: Any, b: Any, where: str = 'grf') -> None:
    """Every field equal (arrays bit for bit, NaN where NaN), the file path aside."""
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        for f in dataclasses.fields(a):
            if f.name != 'path':
                assert_same(getattr(a, f.name), getattr(b, f.name), f'{where}.{f.name}')
    elif isinstance(a, list):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f'{where}[{i}]')
    elif isinstance(a, np.ndarray):
        assert a.shape == b.shape and np.array_equal(a, b, equal_nan=True), where
    else:
        assert a == b, where


@pytest.mark.parametrize('path', FILES, ids=lambda p: p.name)
def test_plates_from_recording_equal_a_fresh_read(path: Path) -> None:
    rec = load_recording(path)
    from_file = load_ground_reactions(path)
    from_rec = load_ground_reactions(rec)
    assert from_file.plates
    assert_same(from_file, from_rec)
    assert (_recorded_analogs(path, rec) is None) == (path in REREAD)


@pytest.mark.parametrize('mips,intel', [('sample01/Eb015si.c3d', 'sample01/Eb015pi.c3d'),
                                        ('sample01/Eb015sr.c3d', 'sample01/Eb015pr.c3d')])
def test_plates_of_a_file_ezc3d_cannot_read(mips: str, intel: str) -> None:
    """ezc3d 1.7 does not read the MIPS processor format; the Recording (header-first reader)
    gives the plates, equal to the Intel file's."""
    mips_rec = load_recording(COMPAT / mips)
    ours = load_ground_reactions(mips_rec)
    ref = load_ground_reactions(COMPAT / intel)
    assert len(ours.plates) == len(ref.plates) == 2
    for p, q in zip(ours.plates, ref.plates):
        assert np.array_equal(p.valid, q.valid) and p.loaded.sum() > 100
        np.testing.assert_array_equal(p.force_n, q.force_n)
        np.testing.assert_array_equal(p.moment_nm, q.moment_nm)
