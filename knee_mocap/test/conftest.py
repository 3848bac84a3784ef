"""Paths to the real sample recordings (tests/data in the repository, see its PROVENANCE.md)."""
from __future__ import annotations

from pathlib import Path

import pytest

from knee_mocap.recording import Recording, load_recording

DATA = (Path(__file__).resolve().parents[2] / 'tests' / 'data').resolve()
PIG_WALK = DATA / 'vicon-pig-walk' / 'PiG_Motion3_FF.c3d'
PIG_STATIC = DATA / 'vicon-pig-walk' / 'PiG_Calibration3_FF.c3d'
STAIRS_C3D = DATA / 'vicon-nexus-stairs' / 'Movement_trial.c3d'
STAIRS_CSV = DATA / 'vicon-nexus-stairs' / 'Movement_trial.csv'
STAIRS_STATIC = DATA / 'vicon-nexus-stairs' / 'Static_trial.c3d'
IMU_WALK = DATA / 'imu-foot-walk'
BUNDLED_WALK = Path(__file__).resolve().parents[1] / 'knee_mocap' / 'data' / 'PiG_Motion3_FF.c3d'


@pytest.fixture(scope='session')
def walk() -> Recording:
    return load_recording(PIG_WALK)


@pytest.fixture(scope='session')
def stairs() -> Recording:
    return load_recording(STAIRS_C3D)
