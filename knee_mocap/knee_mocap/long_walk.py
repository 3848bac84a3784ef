"""Long recordings made from a short one: the long-session test walks (C3D in, C3D out).

A gait-lab session, a treadmill walk or the live serial input lasts minutes to hours, while the
bundled recording is 2.9 s.  Two ways to make a long walk from a real C3D (both written with
ezc3d, so the result goes through the same reader as any recording):

* :func:`repeat_cycle` - one full gait cycle (foot strike to the next foot strike of ``side``)
  repeated ``n_cycles`` times, each copy shifted forward by the distance walked in one cycle, so
  that every marker is continuous: the walk a subject on a long walkway would produce.  The small
  mismatch of each marker between the cycle's two foot strikes (the cycle is not exactly periodic)
  is spread linearly over the cycle, so the copies join without a jump in position.  Model outputs
  (angles, forces, moments, powers, scalars) are repeated as they are.
* :func:`tile_recording` - the whole recording repeated end to end, unchanged: at every seam the
  markers jump back to the start of the walkway (the stress variant: a reference that jumps).

Both files hold no events (a C3D can hold at most 255; the reader finds its own), no analog
channels and no force plates (a plate fixed in the lab does not move with a shifted copy), and
keep every other parameter of the source (PROCESSING subject measurements among them).

Core module: no rclpy.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from knee_mocap.errors import RecordingError

#: the long-session walks of the tests and the soak benchmark (issue 12): 167 copies of the
#: bundled walk's first left cycle (1.08 s) = 18,036 frames, 3 min at 100 Hz, 165 full cycles
#: found by the reader; and the stress walk, the bundled walk tiled 62 times (3 min, 61 jumps).
LONG_WALK_CYCLES = 167
STRESS_WALK_COPIES = 62
#: POINT sub-groups whose labels are model outputs (not positions): repeated, never shifted.
_OUTPUT_GROUPS = ('ANGLES', 'FORCES', 'MOMENTS', 'POWERS', 'SCALARS', 'REACTIONS')
#: C3D frame numbers are 16-bit words in the header.
_MAX_C3D_FRAMES = 65535


def _open(path: Path):  # type: ignore[no-untyped-def]
    import ezc3d
    try:
        return ezc3d.c3d(str(path))
    except (RuntimeError, OSError) as exc:
        raise RecordingError(path, f'cannot read as C3D ({str(exc).splitlines()[0]})') from None


def _strip(c3d, n_frames: int) -> None:  # type: ignore[no-untyped-def]
    """No events, analogs or force plates (see the module docstring)."""
    params = c3d['parameters']
    for group in ('EVENT', 'EVENT_CONTEXT', 'FORCE_PLATFORM'):
        if group in params:
            del params[group]
    analog = params['ANALOG']
    for name in [k for k in analog if k not in ('__METADATA__', 'LABELS', 'RATE', 'USED')]:
        del analog[name]
    analog['LABELS']['value'] = []
    analog['USED']['value'] = np.array([0])
    analog['RATE']['value'] = np.array([0.0])
    c3d['data']['analogs'] = np.zeros((1, 0, 0))
    trial = params.get('TRIAL')
    if trial is not None:
        for name in ('ACTUAL_START_FIELD', 'ACTUAL_END_FIELD'):
            if name in trial:
                del trial[name]


def _write(c3d, points: np.ndarray, residuals: np.ndarray, out: Path) -> Path:  # type: ignore[no-untyped-def]
    n = points.shape[2]
    if n > _MAX_C3D_FRAMES:
        raise ValueError(f'{out}: {n} frames is more than a C3D holds ({_MAX_C3D_FRAMES})')
    c3d['data']['points'] = points
    c3d['data']['meta_points'] = {'residuals': residuals,
                                  'camera_masks': np.zeros((7,) + residuals.shape[1:], bool)}
    c3d['parameters']['POINT']['FRAMES']['value'] = [n]
    _strip(c3d, n)
    out.parent.mkdir(parents=True, exist_ok=True)
    c3d.write(str(out))
    return out


def _cycle_frames(path: Path, side: str) -> tuple[int, int]:
    """The first full cycle of ``side``: frame indices (from 0) of two successive foot strikes."""
    from knee_mocap.events import detect_events, full_cycles
    from knee_mocap.recording import load_recording
    rec = load_recording(path)
    events = list(rec.events) if rec.events else list(detect_events(rec))
    cycles = full_cycles(events, side)
    if not cycles:
        raise RecordingError(path, f'no full gait cycle of side {side!r} (foot strike to foot '
                             'strike) to repeat')
    t0, t1 = cycles[0]
    i0 = int(round(t0 * rec.rate_hz))
    i1 = int(round(t1 * rec.rate_hz))
    if not np.all(rec.valid[i0:i1 + 1]):
        raise RecordingError(path, f'the {side} cycle {t0:.2f}-{t1:.2f} s has frames without '
                             'markers; it cannot be repeated')
    return i0, i1


def repeat_cycle(path: str | Path, out: str | Path, n_cycles: int, side: str = 'left',
                 forward_axis: int | None = None) -> Path:
    """Write ``out``: the first full ``side`` cycle of ``path`` repeated ``n_cycles`` times,
    continuous (module docstring).  Returns ``out``.

    The shift of one copy is the mean displacement of the markers over the cycle in the ground
    plane (the vertical component is 0); ``forward_axis`` (0/1) keeps only that component.
    """
    path, out = Path(path), Path(out)
    if n_cycles < 1:
        raise ValueError(f'repeat_cycle: n_cycles must be >= 1, got {n_cycles}')
    i0, i1 = _cycle_frames(path, side)
    c3d = _open(path)
    pts = np.asarray(c3d['data']['points'], float)          # (4, n_labels, n_frames)
    res = np.asarray(c3d['data']['meta_points']['residuals'], float)
    labels = list(c3d['parameters']['POINT']['LABELS']['value'])
    params = c3d['parameters']['POINT']
    outputs = {lab for g in _OUTPUT_GROUPS if g in params for lab in params[g]['value']}
    is_pos = np.array([lab not in outputs for lab in labels])
    cyc = pts[:3, :, i0:i1 + 1]                                 # frames i0..i1 (both strikes)
    n = i1 - i0                                                  # frames per copy
    # a marker missing (0,0,0) at either strike is left as it is (no shift from it)
    present = np.all(np.abs(cyc[:, :, [0, -1]]) > 0, axis=(0, 2)) & is_pos
    disp = cyc[:, :, -1] - cyc[:, :, 0]                          # (3, n_labels)
    up = int(np.argmax(np.abs(np.mean(cyc[:, present, :], axis=(1, 2)))))
    shift = np.mean(disp[:, present], axis=1)
    shift[up] = 0.0
    if forward_axis is not None:
        keep = np.zeros(3)
        keep[forward_axis] = 1.0
        shift = shift * keep
    ramp = np.arange(n) / n                                      # 0 .. (n-1)/n
    mismatch = np.where(present, disp - shift[:, None], 0.0)     # closes each marker's loop
    one = cyc[:, :, :n] - mismatch[:, :, None] * ramp[None, None, :]
    k = np.repeat(np.arange(n_cycles), n)
    xyz = np.tile(one, (1, 1, n_cycles))
    xyz += np.where(is_pos[None, :, None], shift[:, None, None] * k[None, None, :], 0.0)
    missing = np.tile(np.all(cyc[:, :, :n] == 0, axis=0), (1, n_cycles))
    xyz[:, missing] = 0.0
    points = np.concatenate([xyz, np.ones((1,) + xyz.shape[1:])], axis=0)
    residuals = np.tile(res[:, :, i0:i0 + n], (1, 1, n_cycles))
    return _write(c3d, points, residuals, out)


def tile_recording(path: str | Path, out: str | Path, n_copies: int) -> Path:
    """Write ``out``: the whole recording of ``path`` repeated ``n_copies`` times end to end,
    unchanged (the markers jump back at every seam).  Returns ``out``."""
    path, out = Path(path), Path(out)
    if n_copies < 1:
        raise ValueError(f'tile_recording: n_copies must be >= 1, got {n_copies}')
    c3d = _open(path)
    pts = np.asarray(c3d['data']['points'], float)
    res = np.asarray(c3d['data']['meta_points']['residuals'], float)
    return _write(c3d, np.tile(pts, (1, 1, n_copies)), np.tile(res, (1, 1, n_copies)), out)
