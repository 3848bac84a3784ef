"""Figures of the knee model drawn from the model itself (matplotlib, headless).

    .venv/bin/python -m knee_model.drawing docs/img

writes ``knee_linkage.png`` (the mechanism at 0, 45 and 90 deg flexion), ``knee_kinematics.png``
(kinematic curves with the ANCHORS.md ranges) and ``knee_statics.png`` (seated static hold:
muscle, ligament and contact forces).  Pure module (no rclpy).
"""
from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Any, Sequence

import matplotlib
import numpy as np

from knee_model import inputs
from knee_model.dynamics import KneeDynamics
from knee_model.linkage import FLEXION_RANGE_RAD, KneeLinkage, KneePose

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402


def draw_pose(ax: Any, linkage: KneeLinkage, pose: KneePose, shank_m: float = 0.09) -> None:
    """Draw one pose in the femur frame (mm): condyle, plateau, cruciates, patella, quadriceps."""
    p = linkage.params
    mm = 1e3
    R, r = p.condyle_radius_m * mm, p.patella_radius_m * mm
    P = {k: v * mm for k, v in pose.points.items()}
    ax.add_patch(plt.Circle((0, 0), R, fill=False, color='0.35', lw=1.5))
    ax.plot([0, 0], [0, 0.12 * mm], color='0.35', lw=6, alpha=0.25, solid_capstyle='butt')   # femur shaft
    # tibia: plateau line and shaft outline
    ax.plot(*np.array([P['plateau_posterior'], P['plateau_anterior']]).T, color='k', lw=2.5)
    ang = pose.tibia_angle_rad
    axis = np.array([math.sin(ang), -math.cos(ang)])                  # tibia -y axis (distal), femur frame
    c = P['tibia_origin']
    for off in (-0.022 * mm, 0.022 * mm):
        side = np.array([math.cos(ang), math.sin(ang)]) * off
        start = c + side + axis * 0.032 * mm
        ax.plot(*np.array([start, start + axis * shank_m * mm]).T, color='0.5', lw=1)
    ax.plot(*np.array([P['acl_femur'], P['acl_tibia']]).T, color='tab:red', lw=2, label='ACL')
    ax.plot(*np.array([P['pcl_femur'], P['pcl_tibia']]).T, color='tab:blue', lw=2, label='PCL')
    ax.plot(*np.array([P['acl_femur'], P['pcl_femur']]).T, color='0.35', lw=1, ls=':')
    ax.plot(*np.array([P['acl_tibia'], P['pcl_tibia']]).T, color='k', lw=1, ls=':')
    ax.plot(*P['icr'], marker='x', color='m', ms=8, mew=2, label='ICR')
    ax.plot(*P['contact_point'], marker='o', color='tab:orange', ms=5, label='contact')
    ax.add_patch(plt.Circle(tuple(P['patella_centre']), r, fill=True, fc='wheat', ec='saddlebrown', lw=1.2))
    ax.plot(*np.array([P['tuberosity'], P['patella_distal_pole']]).T, color='saddlebrown', lw=2.5,
            label='patellar ligament')
    tc = P['trochlea_centre']
    ax.add_patch(plt.Circle(tuple(tc), p.trochlea_radius_m * mm, fill=False, color='tab:green', lw=0.8, ls=':'))
    ax.plot(*np.array([tc, P['patella_centre']]).T, color='tab:green', lw=1, ls='--', label='patella guide')
    top = P['patella_proximal_pole']
    qo = P['quadriceps_origin']
    d = (qo - top) / np.linalg.norm(qo - top)
    ax.plot(*np.array([top, top + d * 60]).T, color='tab:purple', lw=3, label='quadriceps tendon')
    h0, h1 = P['hamstring_insertion'], P['hamstring_origin']
    dh = (h1 - h0) / np.linalg.norm(h1 - h0)
    ax.plot(*np.array([h0, h0 + dh * 60]).T, color='tab:cyan', lw=2, ls='-.', label='hamstrings')
    ax.set_aspect('equal')
    ax.set_title(f'{math.degrees(pose.q_rad):.0f}\N{DEGREE SIGN} flexion')
    ax.set_xlabel('x anterior (mm)')


def figure_linkage(linkage: KneeLinkage, angles_deg: Sequence[float] = (0.0, 45.0, 90.0)) -> Any:
    fig, axes = plt.subplots(1, len(angles_deg), figsize=(5.0 * len(angles_deg), 5.6))
    for ax, a in zip(np.atleast_1d(axes), angles_deg):
        draw_pose(ax, linkage, linkage.pose(math.radians(a)))
        ax.set_xlim(-95, 95)
        ax.set_ylim(-125, 70)
        ax.grid(alpha=0.2)
    np.atleast_1d(axes)[0].set_ylabel('y proximal (mm), femur frame')
    np.atleast_1d(axes)[0].legend(loc='lower left', fontsize=7)
    fig.suptitle('Knee linkage (femur frame, origin = condyle-circle centre); drawn by knee_model.drawing')
    fig.tight_layout()
    return fig


def figure_kinematics(linkage: KneeLinkage) -> Any:
    qd = np.linspace(math.degrees(FLEXION_RANGE_RAD[0]), math.degrees(FLEXION_RANGE_RAD[1]), 261)
    s = linkage.sweep(np.radians(qd))
    fig, ax = plt.subplots(2, 2, figsize=(11, 8))
    a = ax[0, 0]
    a.plot(qd, np.degrees(s['patella_flexion_rad']), label='patella flexion')
    a.fill_between(qd[qd >= 40], 0.6 * qd[qd >= 40], 0.85 * qd[qd >= 40], alpha=0.2, color='tab:blue',
                   label='0.6-0.85 x knee (ANCHORS, > 40 deg)')
    a.plot(qd, np.degrees(s['patellar_ligament_angle_rad']), label='patellar ligament angle to tibia axis')
    a.set_ylabel('deg')
    a.legend(fontsize=8)
    a = ax[0, 1]
    a.plot(qd, s['quadriceps_moment_arm_m'] * 1e3, label='quadriceps moment arm dL/dq')
    a.plot(qd, s['hamstring_moment_arm_m'] * 1e3, label='hamstring moment arm')
    a.fill_between([10, 50], [31, 31], [47, 47], alpha=0.2, color='tab:orange',
                   label='effective quadriceps arm 31-47 mm, 10-50 deg')
    a.plot([0, 120], [50, 20], 'k:', label='patellar tendon arm in vivo ~50 -> ~20 mm')
    a.set_ylabel('mm')
    a.legend(fontsize=8)
    a = ax[1, 0]
    a.plot(qd, s['tibia_ap_m'] * 1e3, label='tibia anterior translation (= femoral rollback)')
    a.plot(qd, s['contact_x_tibia_m'] * 1e3, label='contact point on the plateau (x, tibia frame)')
    a.plot(qd, s['icr'][:, 0] * 1e3, label='ICR x (femur frame)')
    a.plot(qd, s['plateau_gap_m'] * 1e3 * 10, label='condyle-plateau gap x 10')
    a.set_ylabel('mm')
    a.set_xlabel('knee flexion (deg)')
    a.legend(fontsize=8)
    a = ax[1, 1]
    a.plot(qd, s['quadriceps_length_m'] * 1e3, label='quadriceps length')
    a.set_ylabel('mm')
    a.set_xlabel('knee flexion (deg)')
    a.legend(fontsize=8)
    for a in ax.ravel():
        a.grid(alpha=0.3)
    fig.suptitle('Knee linkage kinematics (knee kinematics CSV) against ANCHORS.md ranges')
    fig.tight_layout()
    return fig


def figure_statics(model: KneeDynamics) -> Any:
    seated = inputs.thigh(math.pi / 2)
    qd = np.arange(0.0, 120.1, 2.5)
    rows = [model.outputs(model.initial_state(math.radians(a)),
                          model.input_for_static(math.radians(a), seated), seated) for a in qd]
    fig, ax = plt.subplots(figsize=(8, 5))
    for key, lab in (('quadriceps_tension_n', 'quadriceps'), ('hamstring_tension_n', 'hamstrings'),
                     ('patellar_ligament_tension_n', 'patellar ligament'), ('acl_tension_n', 'ACL'),
                     ('pcl_tension_n', 'PCL'), ('contact_force_n', 'tibiofemoral contact')):
        ax.plot(qd, [r[key] for r in rows], label=lab)
    ax.set_xlabel('knee flexion (deg)')
    ax.set_ylabel('N')
    ax.set_title('Seated (thigh horizontal), shank held at rest: forces from the free bodies')
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    return fig


def write_figures(out_dir: Path) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    model = KneeDynamics()
    paths = []
    for name, fig in (('knee_linkage.png', figure_linkage(model.linkage)),
                      ('knee_kinematics.png', figure_kinematics(model.linkage)),
                      ('knee_statics.png', figure_statics(model))):
        path = out_dir / name
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths


if __name__ == '__main__':
    for p in write_figures(Path(sys.argv[1] if len(sys.argv) > 1 else 'docs/img')):
        print(p)
