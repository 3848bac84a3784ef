"""Vicon Nexus CSV export: 'Trajectories', 'Model Outputs' (and 'Devices') sections.

Layout of each section (Nexus 2.x "Export CSV"):

    <section name>            e.g. Trajectories
    <rate>                    e.g. 100
    ,,Subj:LASI,,,Subj:RASI   labels, one per column group (``Subject:Name`` prefix optional)
    Frame,Sub Frame,X,Y,Z,... component names
    ,,mm,mm,mm,...            units
    1,0,123.4,...             data rows (empty field = missing sample)
    <blank line>              ends the section

Trajectory and model-output groups with X, Y, Z components are returned; 9-component bone
outputs (RX..SZ) are skipped.  Errors name the file, section line, marker and frame.
"""
from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from knee_mocap.errors import FormatError, RecordingError
from knee_mocap.readers.base import RawRecording, length_scale

SECTIONS = ('Trajectories', 'Model Outputs', 'Devices', 'Joints', 'Segments')


def _blank(row: list[str]) -> bool:
    return all(not c.strip() for c in row)


def read_nexus_csv(path: Path) -> RawRecording:
    """Parse a Nexus CSV export (see the module docstring)."""
    try:
        text = path.read_text(encoding='utf-8-sig')
    except UnicodeDecodeError as exc:
        raise FormatError(path, f'not a text CSV file (byte {exc.start} is not UTF-8)') from None
    rows = list(csv.reader(io.StringIO(text)))
    sections: dict[str, dict] = {}
    i = 0
    while i < len(rows):
        row = rows[i]
        if _blank(row):
            i += 1
            continue
        name = row[0].strip()
        if name not in SECTIONS:
            raise FormatError(path, f"line {i + 1}: expected a section name"
                              f" ({', '.join(SECTIONS)}), found '{name[:40]}'")
        if i + 4 >= len(rows):
            raise FormatError(path, f"section '{name}' truncated before its data (line {i + 1})")
        rate_field = rows[i + 1][0].strip() if rows[i + 1] else ''
        try:
            section_rate = float(rate_field)
        except ValueError:
            raise FormatError(path, f"section '{name}' line {i + 2}: rate '{rate_field[:20]}' is"
                              ' not a number', field='rate') from None
        labels, comps, units = rows[i + 2], rows[i + 3], rows[i + 4]
        j = i + 5
        data: list[list[str]] = []
        while j < len(rows) and not _blank(rows[j]):
            data.append(rows[j])
            j += 1
        if name in sections:
            raise FormatError(path, f"section '{name}' appears twice (line {i + 1})")
        sections[name] = dict(rate=section_rate, labels=labels, comps=comps, units=units, data=data,
                              line=i + 1)
        i = j
    if not sections:
        raise FormatError(path, 'no Nexus sections found (file empty?)')
    markers: dict[str, np.ndarray] = {}
    outputs: dict[str, np.ndarray] = {}
    subject = None
    rate = None
    frames = None
    scale = 1e-3
    for name in ('Trajectories', 'Model Outputs'):
        if name not in sections:
            continue
        sec = sections[name]
        groups, fr, subj = _parse_section(path, name, sec)
        subject = subject or subj
        if rate is None:
            rate = sec['rate']
        elif sec['rate'] != rate:
            raise FormatError(path, f"section '{name}' rate {sec['rate']} differs from {rate}",
                              field='rate')
        if frames is None:
            frames = fr
        elif len(fr) != len(frames) or np.any(fr != frames):
            raise FormatError(path, f"section '{name}' frames {fr[0]}..{fr[-1]} differ from the"
                              f' trajectories {frames[0]}..{frames[-1]}')
        for label, (arr, unit) in groups.items():
            if name == 'Trajectories':
                scale = length_scale(unit, path, f'{label} units')
                markers[label] = arr
            else:
                outputs[label] = arr
    if rate is None or frames is None:
        raise FormatError(path, "no 'Trajectories' or 'Model Outputs' section")
    analogs: dict[str, np.ndarray] = {}
    a_rate = None
    if 'Devices' in sections:
        a_rate = sections['Devices']['rate']
        analogs = _parse_devices(path, sections['Devices'])
    return RawRecording(path=path, fmt='csv', rate_hz=rate, first_frame=int(frames[0]),
                        markers=markers, marker_scale_to_m=scale, frame_numbers=frames,
                        model_outputs=outputs, analogs=analogs, analog_rate_hz=a_rate,
                        subject_name=subject)


def _groups(labels: list[str], width: int) -> list[tuple[str, int, int]]:
    starts = [(k, labels[k].strip()) for k in range(2, min(len(labels), width))
              if labels[k].strip()]
    out = []
    for idx, (k, lab) in enumerate(starts):
        end = starts[idx + 1][0] if idx + 1 < len(starts) else width
        out.append((lab, k, end))
    return out


def _parse_section(path: Path, name: str, sec: dict
                   ) -> tuple[dict[str, tuple[np.ndarray, str]], np.ndarray, str | None]:
    comps = [c.strip() for c in sec['comps']]
    width = len(comps)
    while width > 2 and not comps[width - 1]:
        width -= 1
    if width < 2 or comps[0] != 'Frame':
        raise FormatError(path, f"section '{name}' line {sec['line'] + 3}: first column must be"
                          f" 'Frame', found '{comps[0][:20] if comps else ''}'", field='Frame')
    data = sec['data']
    if not data:
        raise FormatError(path, f"section '{name}' has no data rows (truncated?)")
    n = len(data)
    table = np.full((n, width), np.nan)
    for r, row in enumerate(data):
        if len(row) < width and not (len(row) >= 1 and r == n - 1 and False):
            frame_txt = row[0].strip() if row else '?'
            raise RecordingError(path, f"section '{name}': row has {len(row)} fields, header has"
                                 f' {width} (wrong columns or truncated line)',
                                 frame=_int_or_none(frame_txt))
        for c in range(width):
            cell = row[c].strip()
            if cell:
                try:
                    table[r, c] = float(cell)
                except ValueError:
                    frame_txt = row[0].strip()
                    lab = _label_at(sec['labels'], c)
                    raise RecordingError(path, f"section '{name}': value '{cell[:20]}' is not a"
                                         f" number (column {c + 1}, '{comps[c]}')", marker=lab,
                                         frame=_int_or_none(frame_txt)) from None
    frames = table[:, 0]
    if not np.all(np.isfinite(frames)) or np.any(frames != np.round(frames)):
        bad = int(np.flatnonzero(~np.isfinite(frames) | (frames != np.round(frames)))[0])
        raise RecordingError(path, f"section '{name}' data row {bad + 1}: frame number missing or"
                             ' not an integer', field='Frame')
    frames = frames.astype(int)
    if len(frames) > 1 and np.any(np.diff(frames) <= 0):
        k = int(np.flatnonzero(np.diff(frames) <= 0)[0])
        raise RecordingError(path, f"section '{name}': frame numbers not increasing ({frames[k]}"
                             f' then {frames[k + 1]})', frame=int(frames[k + 1]), field='Frame')
    groups: dict[str, tuple[np.ndarray, str]] = {}
    subject = None
    units = sec['units']
    for label, start, end in _groups(sec['labels'], width):
        subj, _, short = label.rpartition(':')
        subject = subject or (subj or None)
        comp = comps[start:end]
        if comp[:3] != ['X', 'Y', 'Z'] or len(comp) != 3:
            if name == 'Trajectories':
                raise FormatError(path, f"section '{name}': columns {comp[:4]} are not X, Y, Z",
                                  marker=short)
            continue  # bone outputs (RX..SZ) and scalars
        unit = units[start].strip() if start < len(units) else ''
        groups[short] = (table[:, start:end].copy(), unit or 'mm')
    return groups, frames, subject


def _label_at(labels: list[str], col: int) -> str | None:
    for k in range(min(col, len(labels) - 1), 1, -1):
        if labels[k].strip():
            return labels[k].strip().rpartition(':')[2]
    return None


def _int_or_none(text: str) -> int | None:
    try:
        return int(float(text))
    except (ValueError, TypeError, OverflowError):
        return None


def _parse_devices(path: Path, sec: dict) -> dict[str, np.ndarray]:
    comps = [c.strip() for c in sec['comps']]
    out: dict[str, np.ndarray] = {}
    labels = sec['labels']
    current = ''
    cols: list[tuple[str, int]] = []
    for c in range(2, len(comps)):
        if c < len(labels) and labels[c].strip():
            current = labels[c].strip()
        if comps[c]:
            cols.append((f'{current}.{comps[c]}' if current else comps[c], c))
    for key, c in cols:
        vals = []
        for row in sec['data']:
            cell = row[c].strip() if c < len(row) else ''
            try:
                vals.append(float(cell) if cell else np.nan)
            except ValueError:
                raise RecordingError(path, f"section 'Devices': value '{cell[:20]}' is not a"
                                     ' number', field=key,
                                     frame=_int_or_none(row[0] if row else '')) from None
        out[key] = np.asarray(vals)
    return out


def write_nexus_csv(path: str | Path, markers: dict[str, np.ndarray], rate_hz: float,
                    first_frame: int = 1, subject: str | None = 'Subject',
                    model_outputs: dict[str, np.ndarray] | None = None) -> Path:
    """Write a Nexus-style CSV: a 'Trajectories' section (metres in -> mm written; NaN = blank)
    and optionally a 'Model Outputs' section (values written as given, e.g. degrees)."""
    path = Path(path)
    pre = f'{subject}:' if subject else ''
    lines: list[str] = []

    def section(title: str, data: dict[str, np.ndarray], scale: float, unit: str) -> None:
        names = list(data)
        n = next(iter(data.values())).shape[0]
        width = 2 + 3 * len(names)
        lines.append(title + ',' * (width - 1))
        lines.append(f'{rate_hz:g}' + ',' * (width - 1))
        lines.append(',,' + ','.join(f'{pre}{m},,' for m in names))
        lines.append('Frame,Sub Frame,' + ','.join('X,Y,Z' for _ in names))
        lines.append(',,' + ','.join(f'{unit},{unit},{unit}' for _ in names))
        for i in range(n):
            cells = [str(first_frame + i), '0']
            for m in names:
                cells += ['' if not np.isfinite(v) else f'{v * scale:.5f}' for v in data[m][i]]
            lines.append(','.join(cells))
        lines.append(',' * (width - 1))

    section('Trajectories', markers, 1000.0, 'mm')
    if model_outputs:
        section('Model Outputs', model_outputs, 1.0, 'deg')
    path.write_text('\n'.join(lines) + '\n', encoding='utf-8')
    return path
