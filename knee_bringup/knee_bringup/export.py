"""Exports of a report: per-cycle CSV table, time-normalised curves CSV and OpenSim ``.mot``.

OpenSim motion files (``.mot``, the Storage format) carry a header ending in ``endheader``, then a
tab-separated table whose first column is ``time``.  OpenSim's knee coordinate (``knee_angle_r`` /
``knee_angle_l`` in gait2392 and Rajagopal 2016) is *negative in flexion*, while this project (and
Plug-in Gait) reports flexion positive (``tests/data/PROVENANCE.md``): the writer negates.

Pure module: no rclpy.
"""
from __future__ import annotations

import csv
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from knee_bringup.metrics import CycleError

#: OpenSim's side suffix of its knee coordinate.
OPENSIM_SIDE_SUFFIX: dict[str, str] = {'right': 'r', 'left': 'l'}


def opensim_knee_coordinate(side: str) -> str:
    """OpenSim's knee coordinate name for ``side`` (``'right'`` -> ``'knee_angle_r'``)."""
    try:
        return f'knee_angle_{OPENSIM_SIDE_SUFFIX[side]}'
    except KeyError:
        raise ValueError(f"side: {side!r} is not 'left' or 'right'") from None


def write_mot(path: Path, time_s: np.ndarray, columns: Mapping[str, np.ndarray],
              name: str = 'Coordinates', in_degrees: bool = True) -> None:
    """Write an OpenSim Storage/.mot file: header, then ``time`` and ``columns`` tab-separated.

    ``columns`` values are written as given (the caller converts signs and units); ``nColumns``
    counts the time column, as OpenSim does.
    """
    t = np.asarray(time_s, dtype=float)
    if t.ndim != 1 or t.size == 0:
        raise ValueError(f'{path}: time must be a non-empty 1-D array')
    cols = {k: np.asarray(v, dtype=float) for k, v in columns.items()}
    for k, v in cols.items():
        if v.shape != t.shape:
            raise ValueError(f"{path}: column '{k}' has shape {v.shape}, time {t.shape}")
        if any(ch.isspace() for ch in k) or not k:
            raise ValueError(f"{path}: column name {k!r} must be non-empty without whitespace")
    lines = [
        name,
        'version=1',
        f'nRows={t.size}',
        f'nColumns={len(cols) + 1}',
        f"inDegrees={'yes' if in_degrees else 'no'}",
        '',
        'Units are S.I. units (second, meters, Newtons, ...)',
        "If the header above contains a line with 'inDegrees', this indicates whether rotational"
        ' values are in degrees (yes) or radians (no).',
        '',
        'endheader',
        '\t'.join(['time', *cols]),
    ]
    table = np.column_stack([t, *cols.values()])
    lines += ['\t'.join(f'{x:.8f}' for x in row) for row in table]
    path.write_text('\n'.join(lines) + '\n', encoding='utf-8')


def write_knee_mot(path: Path, time_s: np.ndarray, flexion_deg: np.ndarray, side: str,
                   name: str) -> None:
    """One knee's flexion (deg, + flexion) as an OpenSim motion of ``knee_angle_<r|l>``
    (− flexion).

    Rows where the angle is not finite (a graph run before its first reference) are left out:
    OpenSim cannot read NaN.
    """
    t = np.asarray(time_s, dtype=float)
    q = np.asarray(flexion_deg, dtype=float)
    keep = np.isfinite(q)
    if not keep.any():
        raise ValueError(f'{path}: no finite knee angle to write')
    write_mot(path, t[keep], {opensim_knee_coordinate(side): -q[keep]}, name=name,
              in_degrees=True)


def read_mot(path: Path) -> tuple[dict[str, str], dict[str, np.ndarray]]:
    """Read a ``.mot`` written by :func:`write_mot` (or OpenSim): header entries and columns."""
    text = Path(path).read_text(encoding='utf-8').splitlines()
    try:
        end = next(i for i, line in enumerate(text) if line.strip().lower() == 'endheader')
    except StopIteration:
        raise ValueError(f"{path}: no 'endheader' line (not an OpenSim .mot)") from None
    header = {'name': text[0].strip()}
    for line in text[1:end]:
        if '=' in line:
            k, v = line.split('=', 1)
            header[k.strip()] = v.strip()
    names = text[end + 1].split('\t')
    rows = [line.split('\t') for line in text[end + 2:] if line.strip()]
    data = np.asarray(rows, dtype=float).reshape(len(rows), len(names))
    return header, {n: data[:, j] for j, n in enumerate(names)}


def write_cycle_table(path: Path, errors: Sequence[CycleError],
                      peaks: Mapping[str, Sequence[float]]) -> None:
    """Per-cycle CSV: timing, knee RMSE / peak / mean error (deg) and per-cycle load peaks.

    ``peaks`` maps a column name (``acl_tension_peak_n`` ...) to one value per cycle.
    """
    for k, v in peaks.items():
        if len(v) != len(errors):
            raise ValueError(f"{path}: column '{k}' has {len(v)} values for {len(errors)} cycles")
    with Path(path).open('w', newline='', encoding='utf-8') as fh:
        w = csv.writer(fh)
        w.writerow(['cycle', 't0_s', 't1_s', 'duration_s', 'samples', 'knee_rmse_deg',
                    'knee_peak_abs_error_deg', 'knee_peak_error_time_s', 'knee_mean_error_deg',
                    *peaks])
        for i, e in enumerate(errors):
            w.writerow([e.index, f'{e.t0_s:.4f}', f'{e.t1_s:.4f}', f'{e.duration_s:.4f}',
                        e.samples, f'{e.rmse:.4f}', f'{e.peak_abs_error:.4f}',
                        f'{e.peak_time_s:.4f}', f'{e.mean_error:.4f}',
                        *(f'{float(v[i]):.4f}' for v in peaks.values())])


def write_normalised_table(path: Path, percent: np.ndarray,
                           curves: Mapping[str, np.ndarray]) -> None:
    """Time-normalised curves CSV: ``percent_cycle`` then one column per curve name."""
    p = np.asarray(percent, dtype=float)
    for k, v in curves.items():
        if np.shape(v) != p.shape:
            raise ValueError(f"{path}: column '{k}' has shape {np.shape(v)}, percent {p.shape}")
    with Path(path).open('w', newline='', encoding='utf-8') as fh:
        w = csv.writer(fh)
        w.writerow(['percent_cycle', *curves])
        for i in range(p.size):
            w.writerow([f'{p[i]:.2f}', *(f'{float(v[i]):.5f}' for v in curves.values())])
