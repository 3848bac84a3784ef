"""TRC (OpenSim / Motion Analysis track row column) reader and writer.

    PathFileType  4  (X/Y/Z)  name.trc
    DataRate CameraRate NumFrames NumMarkers Units OrigDataRate OrigDataStartFrame OrigNumFrames
    100  100  293  16  mm  100  1  293
    Frame#  Time  LASI  <tab>  <tab>  RASI ...
            X1  Y1  Z1  X2 ...
    <blank>
    1  0.000  x  y  z ...

Tab separated; empty fields are missing samples.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from knee_mocap.errors import FormatError, RecordingError
from knee_mocap.readers.base import RawRecording, length_scale


def read_trc(path: Path) -> RawRecording:
    try:
        lines = path.read_text(encoding='utf-8-sig').splitlines()
    except UnicodeDecodeError as exc:
        raise FormatError(path, f'not a text TRC file (byte {exc.start} is not UTF-8)') from None
    if len(lines) < 5 or not lines[0].startswith('PathFileType'):
        raise FormatError(path, "not a TRC file (no 'PathFileType' header) or truncated header")
    # the header fields hold no spaces; OpenSim's example TRCs pad them with double tabs
    keys = lines[1].split()
    vals = lines[2].split()
    meta = {k.strip(): v.strip() for k, v in zip(keys, vals)}
    try:
        rate = float(meta['DataRate'])
        n_markers = int(meta['NumMarkers'])
        n_frames_decl = int(meta['NumFrames'])
    except (KeyError, ValueError, OverflowError) as exc:
        raise FormatError(path, f'header line 3 unreadable ({type(exc).__name__}: {exc})',
                          field='DataRate/NumFrames/NumMarkers') from None
    if not (np.isfinite(rate) and rate > 0):
        raise FormatError(path, f'DataRate {rate} is not a positive number', field='DataRate')
    scale = length_scale(meta.get('Units', 'mm'), path, 'Units')
    head = lines[3].split('\t')
    if len(head) < 2 or head[0].strip() != 'Frame#':
        raise FormatError(path, "line 4 must start with 'Frame#' and 'Time'", field='Frame#')
    names = [h.strip() for h in head[2:] if h.strip()]
    if len(names) != n_markers:
        raise FormatError(path, f'{len(names)} marker names on line 4 but NumMarkers ='
                          f' {n_markers}',
                          field='NumMarkers')
    if len(set(n.casefold() for n in names)) != len(names):
        raise FormatError(path, 'duplicate marker names on line 4', field='marker names')
    width = 2 + 3 * n_markers
    rows: list[list[float]] = []
    for ln, line in enumerate(lines[5:], start=6):
        if not line.strip():
            continue
        parts = line.split('\t')
        if len(parts) < width or any(p.strip() for p in parts[width:]):
            raise RecordingError(path, f'line {ln} has {len(parts)} fields, expected {width} '
                                 '(wrong columns or truncated line)', frame=_int(parts[0]))
        row = []
        for c in range(width):
            cell = parts[c].strip()
            if not cell:
                if c < 2:
                    raise RecordingError(path, f'line {ln}: empty frame/time field',
                                         field='Frame#' if c == 0 else 'Time',
                                         frame=_int(parts[0]))
                row.append(np.nan)
                continue
            try:
                row.append(float(cell))
            except ValueError:
                marker = names[(c - 2) // 3] if c >= 2 else None
                raise RecordingError(path, f"line {ln}: value '{cell[:20]}' is not a number",
                                     marker=marker, frame=_int(parts[0]),
                                     field=None if c >= 2 else ('Frame#', 'Time')[c]) from None
        rows.append(row)
    if not rows:
        raise FormatError(path, 'no data rows (truncated?)')
    table = np.asarray(rows)
    if table.shape[0] != n_frames_decl:
        raise FormatError(path, f'{table.shape[0]} data rows but NumFrames = {n_frames_decl} '
                          '(truncated?)', field='NumFrames')
    frames = table[:, 0]
    bad = np.flatnonzero(~np.isfinite(frames) | (frames != np.round(frames)))
    if bad.size:
        raise RecordingError(path, f'line {6 + int(bad[0])}: frame number must be an integer',
                             field='Frame#')
    markers = {name: table[:, 2 + 3 * k: 5 + 3 * k].copy() for k, name in enumerate(names)}
    for arr in markers.values():
        arr[np.all(arr == 0.0, axis=1)] = np.nan
    return RawRecording(path=path, fmt='trc', rate_hz=rate, first_frame=int(frames[0]),
                        markers=markers, marker_scale_to_m=scale, time_s=table[:, 1],
                        frame_numbers=frames.astype(int), up_axis=1)


def _int(text: str) -> int | None:
    try:
        return int(float(text))
    except (ValueError, TypeError, OverflowError):
        return None


def write_trc(path: str | Path, markers: dict[str, np.ndarray], rate_hz: float,
              first_frame: int = 1, units: str = 'mm') -> Path:
    """Write markers (metres, lab frame, NaN = missing) as a TRC file in ``units``."""
    path = Path(path)
    scale = 1.0 / length_scale(units, path, 'units')
    names = list(markers)
    n = next(iter(markers.values())).shape[0]
    lines = [f'PathFileType\t4\t(X/Y/Z)\t{path.name}',
             'DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\t'
             'OrigDataStartFrame\tOrigNumFrames',
             f'{rate_hz:g}\t{rate_hz:g}\t{n}\t{len(names)}\t{units}\t{rate_hz:g}\t'
             f'{first_frame}\t{n}',
             'Frame#\tTime\t' + '\t'.join(f'{m}\t\t' for m in names),
             '\t\t' + '\t'.join(f'X{k + 1}\tY{k + 1}\tZ{k + 1}' for k in range(len(names))),
             '']
    for i in range(n):
        cells = [str(first_frame + i), f'{(first_frame - 1 + i) / rate_hz:.6f}']
        for m in names:
            p = markers[m][i] * scale
            cells += ['' if not np.isfinite(v) else f'{v:.5f}' for v in p]
        lines.append('\t'.join(cells))
    path.write_text('\n'.join(lines) + '\n', encoding='utf-8')
    return path
