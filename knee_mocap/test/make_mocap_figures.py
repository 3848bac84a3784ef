"""Regenerate docs/img/mocap_*.png and print the validation numbers quoted in docs/mocap.md.

    .venv/bin/python knee_mocap/test/make_mocap_figures.py

(Not a test module; it reuses the test suite's sample paths.)  Prints the machine and timings
with the bare ezc3d load time measured in the same run as the baseline.
"""
from __future__ import annotations

import os
import platform
import time
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402

from knee_mocap.angles import compute_knee_angles  # noqa: E402
from knee_mocap.events import (detect_events, full_cycles, match_events,  # noqa: E402
                               normalise_cycles)
from knee_mocap.filters import lowpass  # noqa: E402
from knee_mocap.recording import fill_gaps, load_recording  # noqa: E402

from conftest import PIG_WALK as WALK, STAIRS_C3D as STAIRS, STAIRS_CSV  # noqa: E402

HERE = Path(__file__).resolve().parent
IMG = HERE.parents[1] / 'docs' / 'img'
#: Schwartz et al. 2008 normative knee flexion (ANCHORS.md "Gait"), % cycle -> deg
SCHWARTZ_PCT = np.arange(0, 101, 10)
SCHWARTZ_DEG = np.array([5.5, 18.9, 16.9, 10.8, 6.8, 11.6, 34.1, 59.4, 50.8, 19.0, 5.2])


def rmse(a, b) -> float:
    return float(np.sqrt(np.nanmean((np.asarray(a) - np.asarray(b)) ** 2)))


def accuracy_table() -> None:
    walk, stairs, csv = load_recording(WALK), load_recording(STAIRS), load_recording(STAIRS_CSV)
    print('knee flexion RMSE vs Vicon (deg): file, method, cutoff, left, right')
    for name, rec, labels, ref in (('walk', walk, ('LKneeAnglesV', 'RKneeAnglesV'), walk),
                                   ('stairs/c3d', stairs, ('LKneeAngles', 'RKneeAngles'), stairs),
                                   ('stairs/csv', stairs, ('LKneeAngles', 'RKneeAngles'), csv)):
        for method, cut in (('pig', None), ('pig', 6.0), ('pig', 10.0), ('three_point', 6.0)):
            ka = compute_knee_angles(rec, method, cutoff_hz=cut)
            vals = [rmse(np.degrees(ka.flexion_rad[s]), ref.model_outputs[lab][:, 0])
                    for s, lab in zip(('left', 'right'), labels)]
            print(f'  {name:11s} {method:11s} {str(cut):5s} {vals[0]:7.3f} {vals[1]:7.3f}')
    print('thigh inclination vs PiG hip flexion - pelvic tilt (deg RMSE):')
    ka = compute_knee_angles(walk, 'pig')
    for s, p in (('left', 'L'), ('right', 'R')):
        out = walk.model_outputs
        ref = out[f'{p}HipAnglesV'][:, 0] - out[f'{p}PelvisAnglesV'][:, 0]
        print(f'  {s}: {rmse(np.degrees(ka.thigh_inclination_rad[s]), ref):.2f}')
    print('events vs C3D (frames, mean abs / mean signed):')
    for method in ('zeni', 'zeni_fva'):
        pairs = match_events(detect_events(walk, method=method), walk.events, 0.1)
        for kind in ('heel_strike', 'toe_off'):
            e = np.array([(d.t - r.t) * walk.rate_hz for r, d in pairs if r.event == kind])
            print(f'  {method:8s} {kind:11s} n={e.size} MAE={np.mean(np.abs(e)):.2f} '
                  f'bias={np.mean(e):+.2f}')


def timings() -> None:
    import ezc3d

    print(f'machine: {platform.machine()} {platform.processor() or ""} cpus={os.cpu_count()} '
          f'python {platform.python_version()}')
    for f in (WALK, STAIRS):
        reps = 10
        t0 = time.perf_counter()
        for _ in range(reps):
            ezc3d.c3d(str(f))
        bare = (time.perf_counter() - t0) / reps
        t0 = time.perf_counter()
        for _ in range(reps):
            rec = load_recording(f)
        ours = (time.perf_counter() - t0) / reps
        t0 = time.perf_counter()
        for _ in range(reps):
            compute_knee_angles(rec, 'pig')
        ang = (time.perf_counter() - t0) / reps
        print(f'  {f.name}: bare ezc3d {bare * 1e3:.1f} ms, load_recording {ours * 1e3:.1f} ms '
              f'(x{ours / bare:.2f}), compute_knee_angles(pig) {ang * 1e3:.1f} ms '
              f'({rec.n_frames / ang:.0f} frames/s)')


def fig_pig_vs_vicon() -> None:
    walk, stairs = load_recording(WALK), load_recording(STAIRS)
    fig, axes = plt.subplots(2, 2, figsize=(11, 6.5), sharex='row')
    for row, (rec, labels, title) in enumerate(((walk, ('LKneeAnglesV', 'RKneeAnglesV'),
                                                 'vicon-pig-walk'),
                                                (stairs, ('LKneeAngles', 'RKneeAngles'),
                                                 'vicon-nexus-stairs'))):
        pig = compute_knee_angles(rec, 'pig')
        tp = compute_knee_angles(rec, 'three_point')
        for col, (side, lab) in enumerate(zip(('left', 'right'), labels)):
            ax = axes[row, col]
            ref = rec.model_outputs[lab][:, 0]
            ax.plot(rec.time_s, ref, 'k', lw=3, alpha=0.35, label=f'Vicon {lab}')
            ax.plot(rec.time_s, np.degrees(pig.flexion_rad[side]), 'C0', lw=1.3,
                    label=f'pig (RMSE {rmse(np.degrees(pig.flexion_rad[side]), ref):.2f} deg)')
            ax.plot(rec.time_s, np.degrees(tp.flexion_rad[side]), 'C3--', lw=1.1,
                    label=f'three_point (RMSE {rmse(np.degrees(tp.flexion_rad[side]), ref):.1f})')
            ax.set_title(f'{title}: {side} knee', fontsize=10)
            ax.set_ylabel('knee flexion (deg)')
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=7, loc='upper right')
        axes[row, 0].set_xlabel('time (s)')
        axes[row, 1].set_xlabel('time (s)')
    fig.tight_layout()
    fig.savefig(IMG / 'mocap_pig_vs_vicon.png', dpi=100)
    plt.close(fig)


def fig_events() -> None:
    walk = load_recording(WALK)
    from knee_mocap.angles import sagittal_forward

    up = np.array([0.0, 0.0, 1.0])
    fwd = sagittal_forward(walk.markers, up, walk.n_frames)
    sacrum = 0.5 * (walk.markers['LPSI'] + walk.markers['RPSI'])
    fig, axes = plt.subplots(2, 1, figsize=(10, 5.5), sharex=True)
    zeni = detect_events(walk, method='zeni')
    fva = detect_events(walk)
    for ax, side in zip(axes, ('left', 'right')):
        p = side[0].upper()
        heel = lowpass(np.sum((walk.markers[p + 'HEE'] - sacrum) * fwd, axis=1), 100.0)
        toe = lowpass(np.sum((walk.markers[p + 'TOE'] - sacrum) * fwd, axis=1), 100.0)
        ax.plot(walk.time_s, heel, 'C0', label='heel - sacrum (forward)')
        ax.plot(walk.time_s, toe, 'C2', label='toe - sacrum (forward)')
        for e in walk.events:
            if e.side == side:
                ax.axvline(e.t, color='k', lw=2, alpha=0.3)
        for evs, mk, lab in ((zeni, 'v', 'Zeni 2008'), (fva, 'o', 'Zeni + foot velocity')):
            ts = [e.t for e in evs if e.side == side and e.event == 'heel_strike']
            ax.plot(ts, np.interp(ts, walk.time_s, heel), mk, color='C3', mfc='none', ms=8,
                    label=f'heel strike, {lab}')
        ts = [e.t for e in fva if e.side == side and e.event == 'toe_off']
        ax.plot(ts, np.interp(ts, walk.time_s, toe), 's', color='C1', mfc='none', ms=8,
                label='toe off, Zeni 2008')
        ax.set_ylabel(f'{side}: m')
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=7, ncol=3, loc='lower left')
    axes[0].set_title('grey lines: events stored in PiG_Motion3_FF.c3d', fontsize=9)
    axes[1].set_xlabel('time (s)')
    fig.tight_layout()
    fig.savefig(IMG / 'mocap_events.png', dpi=100)
    plt.close(fig)


def fig_cycle() -> None:
    walk = load_recording(WALK)
    ka = compute_knee_angles(walk, 'pig')
    pct = np.linspace(0, 100, 101)
    fig, ax = plt.subplots(figsize=(6.5, 4))
    for side, c in (('left', 'C0'), ('right', 'C3')):
        cyc = normalise_cycles(ka.time_s, np.degrees(ka.flexion_rad[side]),
                               full_cycles(walk.events, side), valid=ka.valid_side[side])
        m, s = np.nanmean(cyc, axis=0), np.nanstd(cyc, axis=0, ddof=1)
        ax.fill_between(pct, m - s, m + s, color=c, alpha=0.25)
        ax.plot(pct, m, c, label=f'{side} (mean ± SD, {cyc.shape[0]} cycles)')
    ax.plot(SCHWARTZ_PCT, SCHWARTZ_DEG, 'ko', label='Schwartz 2008 normative mean')
    ax.set_xlabel('gait cycle (%)')
    ax.set_ylabel('knee flexion (deg)')
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(IMG / 'mocap_knee_cycle.png', dpi=100)
    plt.close(fig)


def fig_gaps() -> None:
    walk = load_recording(WALK)
    truth = walk.markers['LKNE']
    x = truth.copy()
    x[60:68] = np.nan     # 0.08 s: filled
    x[150:175] = np.nan   # 0.25 s: flagged
    out, gaps = fill_gaps('LKNE', x, walk.time_s, 0.1)
    fig, ax = plt.subplots(figsize=(8, 3.5))
    ax.plot(walk.time_s, truth[:, 2] * 1000, 'k', lw=3, alpha=0.3, label='measured LKNE z')
    ax.plot(walk.time_s, out[:, 2] * 1000, 'C0', label='after gap handling')
    for g in gaps:
        ax.axvspan(walk.time_s[g.start], walk.time_s[g.stop - 1], alpha=0.2,
                   color='C2' if g.filled else 'C3',
                   label=f'{g.duration_s:.2f} s gap: ' + ('spline-filled' if g.filled else
                                                         'too long, frames invalid'))
    err = np.max(np.abs(out[60:68] - truth[60:68])) * 1000
    ax.set_title(f'max_gap_s = 0.1: filled gap max error {err:.2f} mm', fontsize=9)
    ax.set_xlabel('time (s)')
    ax.set_ylabel('mm')
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(IMG / 'mocap_gaps.png', dpi=100)
    plt.close(fig)


if __name__ == '__main__':
    IMG.mkdir(parents=True, exist_ok=True)
    accuracy_table()
    timings()
    fig_pig_vs_vicon()
    fig_events()
    fig_cycle()
    fig_gaps()
    print('figures written to', IMG)
