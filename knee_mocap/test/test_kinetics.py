"""Inverse dynamics (knee_mocap.kinetics): each part against physics with a known answer.

A leg in free fall carries no joint load; a leg standing still carries the load statics gives;
a shank and foot swung about a fixed knee need the moment of a compound pendulum.  The
comparison with Vicon's own Plug-in Gait outputs on real recordings is in test_kinetics_vicon.py.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from knee_mocap.accel import STANDARD_GRAVITY_M_S2 as G
from knee_mocap.kinetics import PIG_SEGMENTS, angular_velocity, inverse_dynamics
from knee_mocap.pig import Frames, LowerLimb

MASS_KG = 70.0
SHANK_M = 0.42
FOOT_M = 0.15
THIGH_M = 0.45
UP = np.array([0.0, 0.0, 1.0])


@dataclass
class Load:
    force_n: np.ndarray
    cop_m: np.ndarray
    free_moment_nm: np.ndarray


def _fixed(n: int, origin: np.ndarray, axes: np.ndarray) -> Frames:
    return Frames(origin=np.repeat(origin[None], n, axis=0), axes=np.repeat(axes[None], n, axis=0))


def _leg(theta: np.ndarray, shift: np.ndarray) -> tuple[LowerLimb, dict[str, np.ndarray]]:
    """A left leg walking +x in a z-up lab: thigh vertical, the shank at ``theta`` from vertical
    (positive forward), the foot at right angles to the shank; ``shift`` (n, 3) moves it all."""
    n = theta.shape[0]
    hip = np.array([0.0, 0.1, 1.0]) + shift
    knee = hip - np.array([0.0, 0.0, THIGH_M])
    s, c = np.sin(theta), np.cos(theta)
    shank_dir = np.stack([s, np.zeros(n), -c], axis=1)           # knee -> ankle
    foot_dir = np.stack([c, np.zeros(n), s], axis=1)             # ankle -> toe
    ankle = knee + SHANK_M * shank_dir
    toe = ankle + FOOT_M * foot_dir
    y = np.repeat(np.array([[0.0, 1.0, 0.0]]), n, axis=0)
    tibia = Frames(origin=ankle, axes=np.stack([foot_dir, y, -shank_dir], axis=2))
    femur = Frames(origin=knee, axes=np.repeat(np.eye(3)[None], n, axis=0))
    pelvis = Frames(origin=hip, axes=np.repeat(np.eye(3)[None], n, axis=0))
    limb = LowerLimb(pelvis=pelvis, hjc={'left': hip}, kjc={'left': knee}, ajc={'left': ankle},
                     femur={'left': femur}, tibia={'left': tibia})
    return limb, {'left': toe}


def _no_load(n: int) -> Load:
    return Load(np.zeros((n, 3)), np.full((n, 3), np.nan), np.zeros((n, 3)))


def _masses() -> tuple[float, float, float, float]:
    """Shank and foot: mass, transverse inertia about their centres (Plug-in Gait table)."""
    sh, ft = PIG_SEGMENTS['shank'], PIG_SEGMENTS['foot']
    m_s, m_f = sh.mass_fraction * MASS_KG, ft.mass_fraction * MASS_KG
    return m_s, m_s * (sh.gyration_ratio * SHANK_M) ** 2, m_f, m_f * (ft.gyration_ratio * FOOT_M) ** 2


def test_a_leg_in_free_fall_carries_no_joint_load() -> None:
    rate = 100.0
    t = np.arange(200) / rate
    shift = np.stack([1.2 * t, 0.1 * t, -0.5 * G * t ** 2], axis=1)   # thrown forward, falling
    limb, toe = _leg(np.full(t.shape, 0.3), shift)
    kin = inverse_dynamics(limb, toe, {'left': _no_load(t.size)}, MASS_KG, rate, t, UP)
    for joint in ('ankle', 'knee', 'hip'):
        # central differences of a parabola are exact: only rounding remains
        assert np.abs(kin.moment_nm_per_kg['left'][joint]).max() < 1e-9
        assert np.abs(kin.force_n['left'][joint]).max() < 1e-6


def test_standing_still_gives_the_moment_of_statics() -> None:
    """A vertical shank standing on a 400 N ground force 5 cm ahead of the ankle: the knee must
    resist 400 N x 5 cm less the foot's weight about the knee (a flexor moment: X < 0)."""
    rate, n, d, fz = 100.0, 50, 0.05, 400.0
    t = np.arange(n) / rate
    limb, toe = _leg(np.zeros(n), np.zeros((n, 3)))
    ankle = limb.ajc['left']
    cop = ankle + np.array([d, 0.0, -0.08])
    load = Load(np.repeat(np.array([[0.0, 0.0, fz]]), n, axis=0), cop, np.zeros((n, 3)))
    kin = inverse_dynamics(limb, toe, {'left': load}, MASS_KG, rate, t, UP)
    m_s, _, m_f, _ = _masses()
    x_foot = PIG_SEGMENTS['foot'].com_fraction * FOOT_M           # foot centre ahead of the knee
    expected_x = -(fz * d - m_f * G * x_foot) / MASS_KG
    assert kin.moment_nm_per_kg['left']['knee'][:, 0] == pytest.approx(expected_x, rel=1e-9)
    # the knee carries the ground force less the weight of shank and foot, along the tibia's z
    assert kin.force_n['left']['knee'][:, 2] == pytest.approx(-(fz - (m_s + m_f) * G), rel=1e-9)
    # ankle: 400 N x 5 cm plantarflexor demand less the foot's weight about the ankle
    assert kin.moment_nm_per_kg['left']['ankle'][:, 0] == pytest.approx(
        (fz * d - m_f * G * x_foot) / MASS_KG, rel=1e-9)
    assert np.abs(kin.power_w_per_kg['left']['knee']).max() < 1e-12
    # the ground's load reduced to the ankle centre (what a model with a rigid foot applies at
    # its ankle): the force as applied, the moment of 400 N at 5 cm ahead and 8 cm below, +y
    # being the lab's left: r x F = (d, 0, -0.08) x (0, 0, fz) = (0, -d fz, 0)
    force, moment = kin.ground_wrench_ankle['left']
    assert force == pytest.approx(load.force_n, abs=1e-12)
    assert moment == pytest.approx(np.repeat(np.array([[0.0, -d * fz, 0.0]]), n, axis=0), abs=1e-9)


def test_a_swinging_shank_needs_the_compound_pendulum_moment() -> None:
    """Shank and foot swung about a fixed knee, theta = A sin(2 pi f t): the knee moment is
    I_knee * theta'' plus gravity's moment, with I_knee from the parallel-axis theorem."""
    rate, amp, freq = 1000.0, 0.6, 1.5
    t = np.arange(2000) / rate
    theta = amp * np.sin(2 * np.pi * freq * t)
    theta_dd = -(2 * np.pi * freq) ** 2 * theta
    limb, toe = _leg(theta, np.zeros((t.size, 3)))
    kin = inverse_dynamics(limb, toe, {'left': _no_load(t.size)}, MASS_KG, rate, t, UP)
    m_s, i_s, m_f, i_f = _masses()
    r_s = PIG_SEGMENTS['shank'].com_fraction * SHANK_M
    foot_c = np.array([SHANK_M, PIG_SEGMENTS['foot'].com_fraction * FOOT_M])   # along, across
    r_f2 = float(foot_c @ foot_c)
    i_knee = i_s + m_s * r_s ** 2 + i_f + m_f * r_f2
    # horizontal lever arms (forward) of the two centres
    x_s = r_s * np.sin(theta)
    x_f = SHANK_M * np.sin(theta) + foot_c[1] * np.cos(theta)
    # about the lab's y axis the shank turns at -theta'; the thigh applies M_y
    m_y = -i_knee * theta_dd - G * (m_s * x_s + m_f * x_f)
    expected_x = -m_y / MASS_KG
    inner = slice(10, -10)       # numpy.gradient's one-sided edges
    got = kin.moment_nm_per_kg['left']['knee'][inner, 0]
    assert np.abs(got - expected_x[inner]).max() < 2e-4 * np.abs(expected_x).max()
    # power: the moment times the relative angular velocity (the thigh stands still)
    w = angular_velocity(limb.tibia['left'].axes, rate)
    theta_d = amp * 2 * np.pi * freq * np.cos(2 * np.pi * freq * t)
    assert w[inner, 1] == pytest.approx(-theta_d[inner], rel=1e-4, abs=1e-6)
    p = kin.power_w_per_kg['left']['knee'][inner]
    assert p == pytest.approx((m_y * w[:, 1])[inner] / MASS_KG, abs=1e-3)


def test_body_mass_must_be_positive() -> None:
    limb, toe = _leg(np.zeros(5), np.zeros((5, 3)))
    with pytest.raises(ValueError, match='body mass'):
        inverse_dynamics(limb, toe, {'left': _no_load(5)}, 0.0, 100.0, np.arange(5) / 100.0, UP)
