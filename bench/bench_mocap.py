#!/usr/bin/env python3
"""Benchmark of the knee_mocap replay pipeline on a 10-minute, 100 Hz recording.

The recording is made by tiling the bundled Vicon sample (PiG_Motion3_FF.c3d, 293 frames) until
it lasts ``--minutes`` (default 10 min = 60 000 frames); each tile is shifted along the walking
direction by the distance walked in one tile, so the markers stay continuous.  It is written as a
C3D with ezc3d, then timed in the same run:

* ``ezc3d load``      - the bare ``ezc3d.c3d(path)`` read (the baseline);
* ``load_recording``  - knee_mocap's reader (units, labels, gap filling);
* ``build_streams``   - everything mocap_node computes before publishing (load, Plug-in Gait
  knee angles, virtual accelerometers and their knee angles, events);
* ``publish``         - building and publishing the JointState / Clock messages in-process on
  real DDS (no subscriber), for ``--publish-frames`` frames.

Kinetics (issue 14, target: at most 2 x the bare ezc3d load of the same file): a second tiled
copy repeats the walk without shifting it, so every tile's steps land on the sample's 3 force
plates (1 kHz analog, 3 x 6 channels; 600,000 samples per channel in 10 minutes).  Timed in the
same run, interleaved:

* ``ezc3d load``                - the bare ``ezc3d.c3d(path)`` read of that file (the baseline);
* ``load_recording + compute_kinetics`` - what ``knee kinetics`` computes before writing: the
  recording, the force plates (from the recording's analog channels), the per-foot ground
  reactions and Plug-in Gait inverse dynamics of both legs;
* ``compute_kinetics`` alone, on the loaded recording.

Frames per second are printed with the ratio of each stage's time to the ezc3d load, plus the
machine (CPU, cores, load average, Python and library versions).  Speed assertions do not belong
in tests; this script only prints numbers.

    .venv/bin/python bench/bench_mocap.py [--minutes 10] [--repeat 3] [--publish-frames 5000]
                                          [--stages all|streams|kinetics]
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import ezc3d
import numpy as np

from knee_mocap.mocap_node import build_streams
from knee_mocap.recording import bundled_recording, load_recording
from machine import describe


def machine_info() -> str:
    import scipy
    return 'machine: ' + describe({'numpy': np.__version__, 'scipy': scipy.__version__,
                                   'ezc3d': getattr(ezc3d, '__version__', '?')})


def tile_sample(out: Path, minutes: float, shift: bool = True) -> int:
    """Write a tiled copy of the bundled sample lasting ``minutes``; returns its frame count.

    ``shift``: each tile's markers move forward by the distance walked in one tile (continuous
    trajectories; after the first tile the feet are no longer over the force plates).  Without
    it the walk repeats over the same plates, so every tile has real plate contacts (kinetics).
    """
    c = ezc3d.c3d(str(bundled_recording()))
    pts = c['data']['points']                       # (4, markers, frames), mm
    analogs = c['data']['analogs']                  # (1, channels, frames * ratio)
    rate = float(c['parameters']['POINT']['RATE']['value'][0])
    n0 = pts.shape[2]
    tiles = int(np.ceil(minutes * 60.0 * rate / n0))
    # walking displacement over one tile (mean over the markers present in both end frames),
    # extrapolated by one frame so the next tile starts where this one would continue
    ok = np.all(np.isfinite(pts[:3, :, [0, -1]]), axis=(0, 2)) & np.any(pts[:3, :, 0] != 0, axis=0)
    step = np.nanmean(pts[:3, ok, -1] - pts[:3, ok, 0], axis=1) * (n0 / (n0 - 1))
    step[2] = 0.0                                   # no vertical drift
    if not shift:
        step[:] = 0.0
    big = np.concatenate([pts[:, :, :] + np.r_[step * k, 0.0][:, None, None] for k in range(tiles)], axis=2)
    n = int(round(minutes * 60.0 * rate))
    big = big[:, :, :n]
    ratio = analogs.shape[2] // n0
    # keep every parameter of the sample (subject, labels, events of the first tile); ezc3d
    # rewrites the frame counts from the data on write
    c['data']['points'] = big
    if analogs.size:
        c['data']['analogs'] = np.tile(analogs, (1, 1, tiles))[:, :, :n * ratio]
    del c['data']['meta_points']                    # residuals / camera masks: not tiled
    _set_last_frame(c, n)
    c.write(str(out))
    return n


def _set_last_frame(c: ezc3d.c3d, n: int) -> None:
    """Vicon's TRIAL:ACTUAL_END_FIELD (the last frame as two 16-bit words, low first, which
    knee_mocap's reader prefers to the header's 16-bit frame numbers) for ``n`` frames."""
    trial = c['parameters'].get('TRIAL', {})
    if 'ACTUAL_START_FIELD' not in trial or 'ACTUAL_END_FIELD' not in trial:
        return
    start = np.asarray(trial['ACTUAL_START_FIELD']['value']).astype(np.int64).ravel()
    first = (int(start[0]) & 0xFFFF) | ((int(start[1]) & 0xFFFF) << 16 if start.size > 1 else 0)
    last = first + n - 1
    words = [(last >> shift) & 0xFFFF for shift in (0, 16)]
    trial['ACTUAL_END_FIELD']['value'] = np.array([w - 65536 if w > 32767 else w for w in words])


def timed_interleaved(stages: dict[str, object], repeat: int) -> dict[str, float]:
    """Best wall time of each stage; the stages alternate within each repetition so that a change
    of machine load (the machine is shared) hits all of them alike.  Results are dropped before the
    next call so that no stage runs with another's data still in memory."""
    import gc

    best = {name: float('inf') for name in stages}
    for _ in range(repeat):
        for name, fn in stages.items():
            gc.collect()
            t0 = time.perf_counter()
            result = fn()
            best[name] = min(best[name], time.perf_counter() - t0)
            del result
    return best


def publish_rate(path: Path, frames: int) -> float:
    """Frames/s of mocap_node's publishing path (fast mode, unlimited) in-process on real DDS."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from knee_mocap.mocap_node import make_node_class

    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, args=['--ros-args', '-p', f'input_file:={path}', '-p', 'fast:=true',
                                  '-p', 'imu_source:=virtual'])
    try:
        node = make_node_class()(context=ctx)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        t0 = time.perf_counter()
        while node.frames_published < frames:
            ex.spin_once(timeout_sec=0.1)
        dt = time.perf_counter() - t0
        n = node.frames_published
        ex.remove_node(node)
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    return n / dt


#: kinetics target of issue 14: load + force plates + inverse dynamics vs the bare ezc3d load
KINETICS_TARGET_X_EZC3D = 2.0


def bench_kinetics(tmp: Path, minutes: float, repeat: int) -> None:
    """The kinetics stages on a tiled recording whose steps all land on the force plates."""
    from knee_mocap.kinetics import compute_kinetics

    path = tmp / 'tiled_plates.c3d'
    t0 = time.perf_counter()
    n = tile_sample(path, minutes, shift=False)
    print(f'\nkinetics: tiled recording over the plates: {n} frames ({n / 100.0 / 60.0:.1f} min'
          f' at 100 Hz, 3 plates at 1 kHz), {path.stat().st_size / 1e6:.1f} MB, written in'
          f' {time.perf_counter() - t0:.2f} s')
    rec = load_recording(path)
    assert rec.n_frames == n
    kin = compute_kinetics(rec)
    used = {s: sum(1 for c in kin.feet.contacts if c.side == s) for s in kin.joints.sides}
    print(f'  {len(kin.feet.contacts)} plate contacts, used per foot {used}, valid knee-moment'
          f' frames {", ".join(f"{s} {int(v.sum())}" for s, v in kin.valid.items())}')
    del kin

    def load_and_kinetics() -> object:
        return compute_kinetics(load_recording(path))

    best = timed_interleaved({
        'ezc3d load (baseline)': lambda: ezc3d.c3d(str(path)),
        'load_recording + compute_kinetics': load_and_kinetics,
        'compute_kinetics (loaded rec.)': lambda: compute_kinetics(rec),
    }, repeat)
    t_ez = best['ezc3d load (baseline)']
    print(f'\n{"stage":36s} {"time s":>9s} {"frames/s":>12s} {"x ezc3d":>8s}')
    for name, t in best.items():
        print(f'{name:36s} {t:9.3f} {n / t:12.0f} {t / t_ez:8.2f}')
    ratio = best['load_recording + compute_kinetics'] / t_ez
    print(f'kinetics (load + force plates + inverse dynamics) = {ratio:.2f} x the ezc3d load'
          f' (target <= {KINETICS_TARGET_X_EZC3D:g}: '
          f'{"met" if ratio <= KINETICS_TARGET_X_EZC3D else "missed"})')


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--minutes', type=float, default=10.0, help='length of the tiled recording')
    ap.add_argument('--repeat', type=int, default=3, help='repetitions (best time is reported)')
    ap.add_argument('--publish-frames', type=int, default=5000,
                    help='frames to publish in the DDS stage (0 = skip it)')
    ap.add_argument('--stages', choices=('all', 'streams', 'kinetics'), default='all',
                    help="'streams': the replay stages only; 'kinetics': the kinetics only")
    args = ap.parse_args()
    print(machine_info())
    with tempfile.TemporaryDirectory() as tmp:
        if args.stages != 'kinetics':
            bench_streams(Path(tmp), args)
        if args.stages != 'streams':
            bench_kinetics(Path(tmp), args.minutes, args.repeat)
    return 0


def bench_streams(tmp: Path, args: argparse.Namespace) -> None:
    """The replay stages on a tiled recording walking on (continuous markers)."""
    path = tmp / 'tiled.c3d'
    t0 = time.perf_counter()
    n = tile_sample(path, args.minutes)
    print(f'tiled recording: {n} frames ({n / 100.0 / 60.0:.1f} min at 100 Hz), '
          f'{path.stat().st_size / 1e6:.1f} MB, written in {time.perf_counter() - t0:.2f} s')
    assert load_recording(path).n_frames == n
    best = timed_interleaved({
        'ezc3d load (baseline)': lambda: ezc3d.c3d(str(path)),
        'load_recording': lambda: load_recording(path),
        'build_streams, markers only': lambda: build_streams(path, imu_source='none'),
        'build_streams + virtual IMU': lambda: build_streams(path),
    }, args.repeat)
    t_ez = best['ezc3d load (baseline)']
    rows = list(best.items())
    print(f'\n{"stage":32s} {"time s":>9s} {"frames/s":>12s} {"x ezc3d":>8s}')
    for name, t in rows:
        print(f'{name:32s} {t:9.3f} {n / t:12.0f} {t / t_ez:8.2f}')
    if args.publish_frames > 0:
        fps = publish_rate(path, min(args.publish_frames, n))
        print(f'{"publish (DDS, fast, no sub.)":32s} {"":9s} {fps:12.0f} '
              f'{(n / fps) / t_ez:8.2f}   (x ezc3d: time for all {n} frames / ezc3d load)')
    print(f'\nreplaying {n} frames in real time takes {n / 100.0:.0f} s; at the publish rate '
          f'{"above" if args.publish_frames else "(not measured)"} fast mode needs '
          f'{(n / fps) if args.publish_frames else float("nan"):.1f} s')


if __name__ == '__main__':
    sys.exit(main())
