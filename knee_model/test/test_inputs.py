"""One declaration of the exogenous inputs (knee_model.inputs): the models, the plant and the
model node take their input vector from it, and a missing or NaN named input is a clear error."""
from __future__ import annotations

import math
import re

import casadi as ca
import numpy as np
import pytest

import rclpy
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from knee_model import inputs
from knee_model.compiled import PlantStepper
from knee_model.dynamics import KneeDynamics, PassiveKnee
from knee_model.model_node import make_node_class
from knee_model.orthosis import OrthosisDynamics
from knee_model.params import default_params
from knee_model.plant import Plant, ThighInput

UNITS = ('rad', 'rad_s', 'rad_s2', 'm', 'm_s', 'm_s2', 'n', 'nm')


def _values(**changes: float) -> dict[str, float]:
    v = {name: 0.1 * (i + 1) for i, name in enumerate(inputs.NAMES)}
    v.update(changes)
    return v


def test_the_declaration_is_ordered_unit_named_and_sized() -> None:
    assert inputs.NW == len(inputs.SIGNALS) == len(inputs.NAMES) == len(set(inputs.NAMES))
    assert inputs.NAMES[:3] == ('thigh_angle_rad', 'thigh_rate_rad_s', 'thigh_acc_rad_s2')
    for i, s in enumerate(inputs.SIGNALS):
        assert inputs.INDEX[s.name] == inputs.index(s.name) == i
        assert re.fullmatch(r'[a-z0-9_]+', s.name) and any(s.name.endswith('_' + u) for u in UNITS), s.name
        assert s.unit and s.description
    assert inputs.zeros().shape == (inputs.NW,) and not inputs.zeros().any()
    assert inputs.symbol().shape == (inputs.NW, 1)


def test_models_plant_and_stepper_take_the_declared_inputs() -> None:
    knee = KneeDynamics()
    orth = OrthosisDynamics(default_params())
    for model in (knee, orth):
        assert model.exogenous_names == inputs.NAMES
        assert model.nw == inputs.NW == int(model.f.size1_in(2))
        assert int(model.output_function.size1_in(2)) == inputs.NW
    assert int(knee.trajectory_function(3).size1_in(2)) == inputs.NW
    assert PlantStepper(knee, 4, compile_c=False).nw == inputs.NW
    for mode, model in (('healthy', knee), ('orthosis', orth)):
        plant = Plant(None, mode, 1000.0, 250.0, 0.1, model=model)
        assert plant.input_names == inputs.NAMES and plant.w.shape == (inputs.NW,)
        plant.set_inputs(_values())
        assert np.array_equal(plant.w, [_values()[n] for n in inputs.NAMES])
    ti = ThighInput()
    # the thigh stream gives the required (femur) signals; the hip and ground signals are at rest
    assert tuple(ti.values) == tuple(s.name for s in inputs.SIGNALS if s.required)
    assert ti.w.shape == (inputs.NW,)


def test_missing_unknown_or_nan_inputs_are_clear_errors() -> None:
    name = [s.name for s in inputs.SIGNALS if s.required][-1]
    optional = [s.name for s in inputs.SIGNALS if not s.required]
    partial = {k: v for k, v in _values().items() if k not in optional}
    assert not inputs.vector(partial)[[inputs.INDEX[k] for k in optional]].any()   # left out: 0
    missing = _values()
    missing.pop(name)
    with pytest.raises(inputs.InputError, match=f"plant inputs: exogenous input '{name}' missing"):
        inputs.vector(missing, 'plant inputs')
    with pytest.raises(inputs.InputError, match=f'{name} is not finite'):
        inputs.vector(_values(**{name: math.nan}))
    with pytest.raises(inputs.InputError, match="unknown exogenous input 'hip_x_mm'"):
        inputs.vector(dict(_values(), hip_x_mm=0.0))
    with pytest.raises(inputs.InputError, match='not a number'):
        inputs.vector(_values(**{name: 'fast'}))            # type: ignore[arg-type]
    with pytest.raises(inputs.InputError, match=f'{inputs.NAMES[0]} is not finite'):
        inputs.check([math.inf] + [0.0] * (inputs.NW - 1))
    with pytest.raises(inputs.InputError, match=f'{inputs.NW + 1} values'):
        inputs.check(np.zeros(inputs.NW + 1))
    with pytest.raises(inputs.InputError, match="unknown exogenous input 'thigh_angle_deg'"):
        inputs.named(inputs.zeros())['thigh_angle_deg']
    with pytest.raises(inputs.InputError, match='differ in length'):
        inputs.matrix({n: np.zeros(3 + (i == 0)) for i, n in enumerate(inputs.NAMES)})
    # the plant keeps its inputs when refused
    plant = Plant(default_params(), 'healthy', 1000.0, 250.0, 0.1)
    plant.set_inputs(_values())
    before = plant.w.copy()
    for bad in (missing, _values(**{name: math.nan})):
        with pytest.raises(inputs.InputError):
            plant.set_inputs(bad)
        assert np.array_equal(plant.w, before)
    with pytest.raises(ValueError, match='not finite'):
        KneeDynamics().input_for_static(0.3, [math.nan] * inputs.NW)


def test_named_access_reads_the_declared_positions() -> None:
    w = inputs.symbol()
    wn = inputs.named(w)
    for i, name in enumerate(inputs.NAMES):
        assert ca.is_equal(wn[name], w[i])
    v = np.arange(inputs.NW, dtype=float)
    assert [inputs.named(v)[n] for n in inputs.NAMES] == list(v)
    assert inputs.as_dict(v) == dict(zip(inputs.NAMES, v))
    rest = inputs.at_rest(v + 1.0)
    for s, r, x in zip(inputs.SIGNALS, rest, v + 1.0):
        assert r == (x if s.held_at_rest else 0.0)
    m = inputs.matrix({n: np.full(4, float(i)) for i, n in enumerate(inputs.NAMES)})
    assert m.shape == (4, inputs.NW) and np.array_equal(m[2], np.arange(inputs.NW))
    # the passive knee and the full knee read the same signals: the same mass with any w
    assert float(PassiveKnee().dynamics.mass_function(0.4)) == pytest.approx(
        float(KneeDynamics().mass_function(0.4)))


def test_recorded_inputs_of_a_side_follow_the_declaration() -> None:
    class Angles:
        sides = ('left',)
        thigh_inclination_rad = {'left': np.array([0.1, 0.2])}
        thigh_rate_rad_s = {'left': np.array([1.0, 2.0])}
        thigh_acc_rad_s2 = {'left': np.array([3.0, 4.0])}

    rec = inputs.recorded(Angles(), 'left')
    assert tuple(rec) == inputs.NAMES
    # no hip centre and no kinetics: the hip is still and nothing loads the foot (0), said so
    assert np.array_equal(inputs.matrix(rec)[1], [0.2, 2.0, 4.0] + [0.0] * (inputs.NW - 3))
    assert any('no hip centre' in n for n in rec.notes) and any('no kinetics' in n for n in rec.notes)
    with pytest.raises(inputs.InputError, match="side 'right' not in the recording"):
        inputs.recorded(Angles(), 'right')


def test_recorded_hip_and_foot_load_from_angles_and_kinetics() -> None:
    """The hip centre differentiated twice (exact for a parabola), the foot's load mapped from
    Plug-in Gait's tibia frame (x anterior, y left, z proximal) to the shank frame (anterior,
    proximal, moment about the right: -y), 0 and not valid where the kinetics are not."""
    n, rate = 20, 100.0
    t = np.arange(n) / rate

    class Angles:
        sides = ('left',)
        rate_hz = rate
        thigh_inclination_rad = {'left': np.full(n, 0.1)}
        thigh_rate_rad_s = {'left': np.zeros(n)}
        thigh_acc_rad_s2 = {'left': np.zeros(n)}
        valid_side = {'left': np.ones(n, bool)}
        hip_sagittal_m = {'left': np.column_stack([1.2 * t + 1.5 * t ** 2, 0.9 - 2.0 * t ** 2])}

    force = np.tile([30.0, 5.0, 700.0], (n, 1))       # anterior 30, left 5, proximal 700 N
    moment = np.tile([1.0, -8.0, 2.0], (n, 1))        # about the left -8: +8 about the right
    ok = np.ones(n, bool)
    ok[:3] = False                                    # e.g. a stance off the plates
    force[~ok] = np.nan
    moment[~ok] = np.nan

    class Joints:
        sides = ('left',)
        ankle_wrench_shank = {'left': (force, moment)}

    class Kinetics:
        joints = Joints()
        valid = {'left': ok}

    rec = inputs.recorded(Angles(), 'left', Kinetics())
    assert np.allclose(rec['hip_acc_x_m_s2'], 3.0) and np.allclose(rec['hip_acc_y_m_s2'], -4.0)
    assert np.all(rec['ankle_force_anterior_n'][ok] == 30.0)
    assert np.all(rec['ankle_force_proximal_n'][ok] == 700.0)
    assert np.all(rec['ankle_moment_nm'][ok] == 8.0)
    for name in inputs.ANKLE_SIGNALS:
        assert np.all(rec[name][~ok] == 0.0)          # never NaN into a model
    assert np.array_equal(rec.valid, ok) and np.array_equal(rec.load_measured, ok)
    assert any('unknown in 3 of 20 frames' in note for note in rec.notes)
    # the hip fixed on request: the femur's turning alone (the default preview's signals)
    still = inputs.recorded(Angles(), 'left', hip_motion=False)
    assert not still['hip_acc_x_m_s2'].any() and not still['hip_acc_y_m_s2'].any()
    assert inputs.THIGH_SIGNALS == tuple(s.name for s in inputs.SIGNALS if s.required)


def test_model_node_input_vector_comes_from_the_declaration() -> None:
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx)
    node = make_node_class()(context=ctx, parameter_overrides=[Parameter('compile_plant', value=False),
                                                               Parameter('side', value='left')])
    try:
        assert node.plant.input_names == inputs.NAMES and node.plant.w.shape == (inputs.NW,)
        msg = JointState()
        msg.header.stamp.sec = 1
        msg.name = ['left_thigh_inclination']
        msg.position, msg.velocity = [0.3], [0.5]
        node._on_vicon(msg)
        expected = inputs.vector({'thigh_angle_rad': 0.3, 'thigh_rate_rad_s': 0.5, 'thigh_acc_rad_s2': 0.0})
        assert np.array_equal(node.plant.w, expected)
        msg.header.stamp.sec = 2
        msg.position = [math.nan]
        node._on_vicon(msg)                      # rejected (not finite): the inputs are kept
        assert np.array_equal(node.plant.w, expected)
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
