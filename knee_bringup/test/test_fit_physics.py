"""Physics check of the fitting study (issue 6 section 3).

With stiff straps the optimiser must put the hinge near the knee's mean instantaneous centre of
rotation over the flexion the recorded gait uses, and the chosen design must piston less than a
hinge 15 mm off.  The study runs in 'kinematic' mode: the pistoning forced by the hinge on the
project's knee linkage (knee_model.linkage) along the recorded flexion path.  The second test
shows that this kinematic pistoning is the cuff sliding of the dynamic orthosis model
(knee_model.orthosis.OrthosisDynamics) in the stiff-strap limit.

Data: the bundled Vicon walk (knee_mocap/data/PiG_Motion3_FF.c3d, two full cycles a side) and its
static trial for the subject.
"""
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from knee_bringup.fitting.design import load_design_space
from knee_bringup.fitting.evaluate import (EvalContext, instantaneous_centres, kinematic_pistoning_m,
                                           load_gait_cases, tibia_path)
from knee_bringup.fitting.executor import ResultStore, Runner
from knee_bringup.fitting.study import optimise, rank, sample_designs
from knee_bringup.fitting.subject import subject_from_static
from knee_mocap.recording import load_recording
from knee_model import inputs
from knee_model.linkage import KneeLinkage
from knee_model.orthosis import HingeKnee, OrthosisDynamics, OrthosisLinkage, OrthosisParams

DATA = Path(__file__).resolve().parents[2] / 'knee_mocap' / 'knee_mocap' / 'data'
STIFF = 1.0e6   # N/m: "stiff straps", 200x the interface stiffness of ANCHORS.md (2.1-4.5 N/mm)
ICR_TOLERANCE_M = 0.004
"""Stated tolerance: 4 mm, about 1.5x the spread (SD) of the instantaneous centre over the gait's
flexion path (2.7 mm antero-posterior, 1.9 mm proximo-distal), since no single fixed hinge can
follow a moving centre exactly."""


@pytest.fixture(scope='module')
def context():
    subj = subject_from_static(load_recording(DATA / 'PiG_Calibration3_FF.c3d'))
    cases = load_gait_cases([DATA / 'PiG_Motion3_FF.c3d'], subj, stance=False)   # kinematic
    return EvalContext(subject=subj, cases=tuple(cases), mode='kinematic')


def _space(tmp_path: Path):
    doc = {
        'study': 'stiff_strap_hinge_placement',
        'motors': ['flat_70w'],
        'fixed': {'thigh_strap_stiffness_n_m': STIFF, 'shank_strap_shear_stiffness_n_m': STIFF,
                  'shank_strap_normal_stiffness_n_m': STIFF, 'rom_max_rad': 1.2},
        'free': {'hinge_offset_anterior_m': [-0.04, 0.04], 'hinge_offset_proximal_m': [-0.04, 0.04]},
        'objective': 'pistoning_kinematic_rms_mm',
        'sampling': {'method': 'sobol', 'samples': 8, 'seed': 3},
        'optimisation': {'method': 'COBYQA', 'max_evaluations': 40},
    }
    p = tmp_path / 'stiff.yaml'
    p.write_text(yaml.safe_dump(doc), encoding='utf-8')
    return load_design_space(p)


def test_optimiser_puts_the_hinge_at_the_mean_instantaneous_centre(context, tmp_path):
    space = _space(tmp_path)
    with Runner(context, ResultStore(tmp_path / 'study'), workers=1, progress=False) as runner:
        sampled = runner.evaluate(sample_designs(space), 'sampling')
        start = rank(sampled, space)[0]
        opt = optimise(space, start, runner.evaluate)
        best = rank(sampled + opt.evaluations, space)[0]
    hinge = np.array([best['design']['values']['hinge_offset_anterior_m'],
                      best['design']['values']['hinge_offset_proximal_m']])
    # the knee's mean instantaneous centre over the flexion the gait uses (both sides' cycles)
    centres = []
    for case in context.cases:
        kl = KneeLinkage(context.subject.knee_params(case.side))
        centres.append(instantaneous_centres(kl, case.flexion_in_cycles()))
    mean_icr = np.concatenate(centres).mean(axis=0)
    assert np.linalg.norm(mean_icr) > 0.010          # not trivially the condyle centre
    assert np.linalg.norm(hinge - mean_icr) < ICR_TOLERANCE_M
    # the same with the centre averaged uniformly over the flexion range instead of over time
    q_all = np.concatenate([c.flexion_in_cycles() for c in context.cases])
    kl = KneeLinkage(context.subject.knee_params('left'))
    range_icr = instantaneous_centres(kl, np.linspace(q_all.min(), q_all.max(), 200)).mean(axis=0)
    assert np.linalg.norm(hinge - range_icr) < ICR_TOLERANCE_M
    # the optimum improved on the sample, and beats a hinge 15 mm off in every direction
    assert best['metrics']['pistoning_kinematic_rms_mm'] <= start['metrics']['pistoning_kinematic_rms_mm']
    chosen = best['metrics']['pistoning_kinematic_rms_mm']
    offs = [space.design({'hinge_offset_anterior_m': hinge[0] + dx, 'hinge_offset_proximal_m': hinge[1] + dy},
                         name=f'off_{dx}_{dy}')
            for dx, dy in ((0.015, 0.0), (-0.015, 0.0), (0.0, 0.015), (0.0, -0.015))]
    with Runner(context, ResultStore(tmp_path / 'study'), workers=1, progress=False) as runner:
        off_results = [runner.evaluate([d])[0] for d in offs]
    for r in off_results:
        assert r['feasible'], r['reason']
        # first-order sliding of a 15 mm offset is 2 e sin(theta/2) (ANCHORS.md): several mm RMS
        assert r['metrics']['pistoning_kinematic_rms_mm'] > chosen + 4.0
        assert r['metrics']['pistoning_kinematic_peak_mm'] > best['metrics']['pistoning_kinematic_peak_mm']


def test_kinematic_pistoning_is_the_stiff_strap_cuff_sliding_of_the_dynamic_model():
    # a hinge knee (pure rotation about the condyle centre) and a hinge 11.2 mm off it:
    # dynamic model at static equilibrium with stiff straps vs the kinematic evaluation
    e = (0.010, -0.005)
    p = OrthosisParams(hinge_offset_anterior_m=e[0], hinge_offset_proximal_m=e[1],
                       thigh_strap_stiffness_n_m=STIFF, shank_strap_shear_stiffness_n_m=STIFF,
                       shank_strap_normal_stiffness_n_m=STIFF)
    knee = HingeKnee(shank_mass_kg=4.5, shank_com_distal_m=0.25, shank_inertia_kg_m2=0.08, femur_length_m=0.40)
    dyn = OrthosisDynamics(None, p, knee=knee)
    q = np.radians([5.0, 20.0, 40.0])
    o, a = tibia_path(knee, q)
    o0, a0 = tibia_path(knee, np.array([0.0]))
    kin = kinematic_pistoning_m(OrthosisLinkage(p), o, a, o0[0], float(a0[0]))
    # ANCHORS.md first-order formula for a hinge knee: s = 2 |e| sin(theta/2), exact here
    assert kin == pytest.approx(2 * math.hypot(*e) * np.sin(q / 2), abs=1e-9)
    for qq, k in zip(q, kin):
        x, u = dyn.static_equilibrium(float(qq))
        sim = dyn.outputs(x, [u], inputs.zeros())['cuff_sliding_m']
        # the shells may turn slightly against the bones under gravity: 6 % or 0.1 mm
        assert sim == pytest.approx(k, rel=0.06, abs=1e-4)
