"""Feasibility verdicts of a design evaluation, each with its reason (issue 6 section 2), on the
bundled Vicon walk (kinematic mode: geometry and range only, fast)."""
import math
from pathlib import Path

import numpy as np
import pytest

from knee_bringup.fitting.design import Design, default_values, load_motor_catalogue
from knee_bringup.fitting.evaluate import EvalContext, evaluate_design, load_gait_cases
from knee_bringup.fitting.subject import subject_from_static
from knee_mocap.recording import load_recording
from knee_model.orthosis import OrthosisLinkage, OrthosisParams

DATA = Path(__file__).resolve().parents[2] / 'knee_mocap' / 'knee_mocap' / 'data'


@pytest.fixture(scope='module')
def context():
    subj = subject_from_static(load_recording(DATA / 'PiG_Calibration3_FF.c3d'))
    return EvalContext(subject=subj, cases=tuple(load_gait_cases([DATA / 'PiG_Motion3_FF.c3d'], subj,
                                                                stance=False)),
                       mode='kinematic')


def _design(**changes):
    vals = default_values()
    vals.update(changes)
    return Design('d', vals, load_motor_catalogue()['flat_70w'])


def test_cases_are_the_full_cycles_of_the_recording(context):
    # PiG_Motion3_FF.c3d: three heel strikes a side -> two full cycles a side (PROVENANCE.md)
    assert [c.side for c in context.cases] == ['left', 'right']
    for c in context.cases:
        assert len(c.cycles) == 2
        for t0, t1 in c.cycles:
            assert 0.9 < t1 - t0 < 1.3          # adult stride 1.0-1.25 s (ANCHORS.md)
        q = np.degrees(c.flexion_in_cycles())
        assert 50.0 < q.max() < 75.0            # swing peak 60-70 deg (ANCHORS.md)


def test_default_design_is_feasible_and_pistons_as_the_linkage_says(context):
    r = evaluate_design(_design(), context)
    assert r['feasible'] and r['reason'] is None
    # hinge at the condyle centre, knee centre 5-15 mm away: a peak of 10-25 mm over -5..62 deg
    assert 10.0 < r['metrics']['pistoning_kinematic_peak_mm'] < 25.0
    assert r['metrics']['orthosis_mass_kg'] == pytest.approx(5.5)


def test_a_link_too_short_cannot_assemble(context):
    r = evaluate_design(_design(patella_link_length_m=0.03), context)
    assert not r['feasible'] and r['reason'].startswith('cannot assemble')
    assert 'patella_link_length_m' in r['reason'] and 'screw_stroke' in r['reason']


def test_a_short_stroke_cannot_reach_the_range_the_gait_needs(context):
    # stroke end at the screw length of 40 deg: the gait needs ~62 deg (ROM limit 90 deg)
    s40 = float(OrthosisLinkage(OrthosisParams()).screw_length(math.radians(40.0)))
    r = evaluate_design(_design(screw_stroke_max_m=s40), context)
    assert not r['feasible'] and r['reason'].startswith('cannot reach the range')
    assert '40.0 deg' in r['reason']
    # ... but a range-of-motion limit of 35 deg clips the reference, and the design fits again
    r2 = evaluate_design(_design(screw_stroke_max_m=s40, rom_max_rad=math.radians(35.0)), context)
    assert r2['feasible']
    assert r2['metrics']['rom_clipped_deg'] > 20.0
