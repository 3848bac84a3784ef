"""Reference handling (preview, hold-last, ROM limits) and the controller parameter file."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from knee_model import inputs

from knee_orthosis_ctrl.params import (PARAMETER_SPECS, ControllerParams, default_params_path,
                                       load_controller_params)
from knee_orthosis_ctrl.reference import LiveReference, RecordedReference, RomLimits

ROM = RomLimits(0.0, math.radians(90.0))


def test_preview_interpolates_the_future_and_applies_rom() -> None:
    t = np.arange(0.0, 1.0, 0.01)
    q = np.radians(50.0) * np.sin(2 * np.pi * t) + np.radians(40.0)   # -10 .. 90 deg
    ref = RecordedReference(t, q, ROM)
    win = ref.window(0.105, 20, 0.01)
    tk = 0.105 + 0.01 * np.arange(21)
    expected = np.clip(np.radians(50.0) * np.sin(2 * np.pi * tk) + np.radians(40.0), 0, ROM.max_rad)
    # linear interpolation of a 100 Hz sine: error <= (2 pi)^2 A h^2 / 8 ~ 4e-3 rad
    assert np.max(np.abs(win.flexion_rad - expected)) < 4e-3
    assert np.all(win.flexion_rad >= 0.0) and np.all(win.flexion_rad <= ROM.max_rad)
    # rate reference: derivative of the clipped reference (0 where clipped)
    clipped = ref.window(0.75, 0, 0.01)                               # sin(1.5 pi) = -1 -> -10 deg
    assert clipped.flexion_rad[0] == 0.0 and clipped.flexion_rate_rad_s[0] == 0.0
    mid = ref.window(0.0, 0, 0.01)
    assert mid.flexion_rate_rad_s[0] == pytest.approx(np.radians(50.0) * 2 * np.pi, rel=0.01)
    # beyond the end: hold the last value
    late = ref.window(5.0, 3, 0.01)
    assert np.all(late.flexion_rad == ref.flexion_rad[-1]) and np.all(late.flexion_rate_rad_s == 0)


@settings(max_examples=200, deadline=None)
@given(start=st.floats(-0.5, 12.5), exact=st.booleans(), seed=st.integers(0, 2 ** 16))
def test_the_preview_interpolates_as_numpy_interp_to_the_last_bit(start: float, exact: bool,
                                                                  seed: int) -> None:
    """The window interpolates every signal with one search (``reference._Interpolant``): the
    values are numpy.interp's, bit for bit, inside the recording, on its samples and past
    either end (an irregular 12 s recording, every input signal carried)."""
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.005, 0.015, 1200))
    signals = {name: rng.normal(size=t.size) for name in inputs.NAMES}
    ref = RecordedReference(t, rng.uniform(0.1, 1.5, t.size), ROM, signals=signals)
    if exact:
        start = float(t[int(rng.integers(0, t.size))])
    win = ref.window(start, 30, 0.01)
    tk = start + 0.01 * np.arange(31)
    assert np.array_equal(win.flexion_rad, np.interp(tk, ref.time_s, ref.flexion_rad))
    qd = np.interp(tk, ref.time_s, ref.flexion_rate_rad_s)
    qd[(tk < t[0]) | (tk > t[-1])] = 0.0
    assert np.array_equal(win.flexion_rate_rad_s, qd)
    for i in range(inputs.NW):
        assert np.array_equal(win.w[:, i], np.interp(tk, ref.time_s, ref.w[:, i])), i


def test_preview_fills_invalid_frames_and_rejects_bad_arrays() -> None:
    t = np.arange(0.0, 0.1, 0.01)
    q = np.linspace(0.1, 0.2, 10)
    q_gap = q.copy()
    q_gap[3:6] = np.nan
    ref = RecordedReference(t, q_gap, ROM)
    assert np.allclose(ref.flexion_rad, q)
    with pytest.raises(ValueError, match='time_s'):
        RecordedReference(t[::-1], q, ROM)
    with pytest.raises(ValueError, match='thigh_angle_rad'):
        RecordedReference(t, q, ROM, thigh_angle_rad=np.zeros(3))
    with pytest.raises(ValueError, match='flexion_rad'):
        RecordedReference(t, np.full(10, np.nan), ROM)
    with pytest.raises(ValueError, match='min_rad'):
        RomLimits(1.0, 0.5)


def test_live_reference_holds_last_and_rejects_reordered_and_nan() -> None:
    live = LiveReference(ROM)
    with pytest.raises(ValueError, match='no valid reference'):
        live.window(0.0, 5, 0.01)
    assert live.update(1.00, 0.3, 0.1, 1.0)
    assert live.update(1.01, 0.4, 0.11, 1.2)
    assert not live.update(1.005, 0.9, 0.0, 0.0)          # reordered: older than the newest
    assert not live.update(1.01, 0.9, 0.0, 0.0)           # repeated stamp
    assert not live.update(1.02, math.nan)
    assert not live.update(math.inf, 0.2)
    assert live.update(1.03, 3.0, 0.12, 1.2)               # out of range: clamped to 90 deg
    win = live.window(1.03, 4, 0.01)
    assert np.all(win.flexion_rad == ROM.max_rad) and np.all(win.flexion_rate_rad_s == 0.0)
    # thigh acceleration from successive rates: (1.2 - 1.2) / 0.02 = 0
    assert np.allclose(win.w, inputs.thigh(0.12, 1.2, 0.0))
    assert (live.accepted, live.rejected_reordered, live.rejected_non_finite) == (3, 2, 2)


@settings(max_examples=3500, deadline=None, derandomize=True, database=None)
@given(st.lists(st.tuples(st.floats(allow_nan=True, allow_infinity=True),
                          st.floats(allow_nan=True, allow_infinity=True),
                          st.floats(allow_nan=True, allow_infinity=True),
                          st.floats(allow_nan=True, allow_infinity=True)), max_size=30))
def test_live_reference_window_always_finite_within_rom(samples: list) -> None:
    live = LiveReference(ROM)
    newest = -math.inf
    for stamp, q, th, thd in samples:
        accepted = live.update(stamp, q, th, thd)
        if accepted:
            assert stamp > newest
            newest = stamp
    if live.has_sample:
        win = live.window(newest, 10, 0.01)
        assert np.all(np.isfinite(win.flexion_rad)) and np.all(np.isfinite(win.w))
        assert np.all((win.flexion_rad >= ROM.min_rad) & (win.flexion_rad <= ROM.max_rad))
        assert abs(win.w[0, 2]) <= 200.0


def test_packaged_yaml_holds_every_parameter_with_its_spec() -> None:
    params = load_controller_params()
    assert isinstance(params, ControllerParams)
    assert set(params.as_dict()) == set(PARAMETER_SPECS)
    assert params.rate_hz == 100.0                         # the default rate
    assert params.orthosis_rom_min_rad == 0.0
    assert params.orthosis_rom_max_rad == pytest.approx(math.radians(90.0), abs=1e-4)
    for name, value in params.as_dict().items():
        spec = PARAMETER_SPECS[name]
        if spec.choices:
            assert value in spec.choices
        elif isinstance(value, bool):
            assert spec.min_value is None and spec.max_value is None, name
        else:
            assert spec.min_value <= value <= spec.max_value, name
    assert params.latch_faults is False                    # off in simulation (issue 12)
    assert default_params_path().name == 'controller.yaml'


def test_partial_override_file_and_errors_name_the_field(tmp_path: Path) -> None:
    good = tmp_path / 'p.yaml'
    good.write_text('controller_node:\n  ros__parameters:\n'
                    '    horizon_steps: 30\n    mode: orthosis\n')
    p = load_controller_params(good)
    assert p.horizon_steps == 30 and p.rom_max_rad == p.orthosis_rom_max_rad
    only_model = tmp_path / 'm.yaml'
    only_model.write_text('model_node:\n  ros__parameters:\n    x: 1\n')
    assert load_controller_params(only_model) == load_controller_params()
    for body, field in [('horizon_steps: 0', 'horizon_steps'), ('rate_hz: .nan', 'rate_hz'),
                        ('mode: flying', 'mode'), ('no_such: 1', 'no_such'),
                        ('horizon_steps: 2.5', 'horizon_steps'),
                        ('latch_faults: 1', 'latch_faults'), ('recovery_steps: 0', 'recovery_steps')]:
        bad = tmp_path / f'{field}.yaml'
        bad.write_text(f'controller_node:\n  ros__parameters:\n    {body}\n')
        with pytest.raises(ValueError, match=field) as info:
            load_controller_params(bad)
        assert str(bad) in str(info.value)
    with pytest.raises(OSError, match='missing.yaml'):
        load_controller_params(tmp_path / 'missing.yaml')
    with pytest.raises(ValueError, match='orthosis_rom_min_rad'):
        load_controller_params().replace(orthosis_rom_min_rad=1.6, orthosis_rom_max_rad=1.5)


def test_a_repeated_recording_previews_the_next_pass() -> None:
    """``repeat`` passes back to back (the mocap node's ``repeat``): the preview at t + k dt of
    pass 2 is the recording's at the same place, and holds after the last pass."""
    t = np.arange(0.0, 2.0, 0.01)
    q = 0.5 + 0.3 * np.sin(2 * np.pi * t / 2.0)
    ref = RecordedReference(t, q, RomLimits(-1.0, 2.0))
    ref.repeat = 3
    assert ref.period_s == pytest.approx(2.0)
    w1 = ref.window(0.3, 20, 0.01)
    w2 = ref.window(0.3 + 2.0, 20, 0.01)
    assert w2.flexion_rad == pytest.approx(w1.flexion_rad, abs=1e-12)
    assert w2.t_s == pytest.approx(w1.t_s + 2.0)            # the window's own times
    across = ref.window(1.95, 20, 0.01)                     # into pass 2
    assert across.flexion_rad[-1] == pytest.approx(np.interp(0.15, t, q), abs=1e-9)
    after = ref.window(6.5, 5, 0.01)                        # past the 3 passes: held
    assert np.allclose(after.flexion_rad, q[-1]) and np.allclose(after.flexion_rate_rad_s, 0.0)


def test_live_reference_carries_the_patients_intent_in_assist_mode() -> None:
    """Assist mode, live stream: the sample's unclipped knee angle and its rate are the
    patient's intended ones over the horizon (what the model node gives the plant for the frame);
    the tracked reference stays clipped to the range of motion; a NaN rate is taken as 0; other
    modes carry no intent."""
    rom = RomLimits(0.0, 1.5)
    live = LiveReference(rom, intent=True)
    assert live.update(1.0, -0.05, 0.3, 0.1, flexion_rate_rad_s=2.5)
    win = live.window(1.0, 4, 0.01)
    w = inputs.named(win.w.T)
    assert np.all(win.flexion_rad == 0.0)                          # clipped to the ROM
    assert np.all(w['intended_knee_flexion_rad'] == -0.05)         # what the patient intends
    assert np.all(w['intended_knee_flexion_rate_rad_s'] == 2.5)
    assert live.update(1.01, 0.2, 0.3, 0.1, flexion_rate_rad_s=math.nan)
    assert np.all(inputs.named(live.window(1.01, 2, 0.01).w.T)['intended_knee_flexion_rate_rad_s'] == 0.0)
    plain = LiveReference(rom)
    assert plain.update(1.0, 0.4, 0.3, 0.1, flexion_rate_rad_s=2.5)
    assert np.all(inputs.named(plain.window(1.0, 2, 0.01).w.T)['intended_knee_flexion_rad'] == 0.0)


def test_a_segment_is_the_recording_over_its_samples_with_its_own_range_of_motion() -> None:
    """``RecordedReference.segment`` (one gait cycle for the fitting study's closed loop): the
    same signals and stance data over the samples, the range of motion re-applied to the
    unclipped angle, and a preview that starts at the segment's first sample."""
    t = np.arange(0.0, 2.0, 0.01)
    q = np.radians(50.0) * np.sin(2 * np.pi * t) + np.radians(40.0)      # -10 .. 90 deg
    thigh = 0.3 * np.cos(2 * np.pi * t)
    load = 700.0 * (np.sin(2 * np.pi * t) > 0)
    ref = RecordedReference(t, q, RomLimits(-math.pi, math.pi), thigh_angle_rad=thigh,
                            ankle_force_proximal_n=load)
    ref.load_measured = t < 1.5
    ref.hip_velocity_m_s = np.column_stack([np.full_like(t, 1.2), np.zeros_like(t)])
    seg = ref.segment(50, 150, ROM)
    assert seg.time_s[0] == t[50] and seg.time_s.size == 100 and seg.t_start == t[50]
    assert seg.carried == ref.carried == ('thigh_angle_rad', 'ankle_force_proximal_n')
    np.testing.assert_array_equal(seg.w, ref.w[50:150])
    np.testing.assert_array_equal(seg.raw_flexion_rad, q[50:150])
    np.testing.assert_array_equal(seg.flexion_rad, np.clip(q[50:150], 0.0, ROM.max_rad))
    assert seg.load_measured is not None and seg.hip_velocity_m_s is not None
    np.testing.assert_array_equal(seg.load_measured, t[50:150] < 1.5)
    assert seg.hip_velocity_m_s.shape == (100, 2) and not seg.thigh_only
    assert seg.stance_frame(0)[0] == (1.2, 0.0)
    win = seg.window(seg.t_start, 5, 0.01)
    np.testing.assert_allclose(win.flexion_rad, seg.flexion_rad[:6])
    with pytest.raises(ValueError, match='segment'):
        ref.segment(10, 11)
