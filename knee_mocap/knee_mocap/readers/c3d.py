"""C3D reader (ezc3d): markers, model outputs (angles, forces ...), PROCESSING, EVENT, analogs."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from knee_mocap.errors import FormatError
from knee_mocap.readers.base import RawEvent, RawRecording, length_scale

#: POINT sub-groups whose labels are model outputs, not marker trajectories.
_OUTPUT_GROUPS = ('ANGLES', 'FORCES', 'MOMENTS', 'POWERS', 'SCALARS', 'REACTIONS')


def _values(params: dict, group: str, name: str, default: Any = None) -> Any:
    try:
        return params[group][name]['value']
    except (KeyError, TypeError):
        return default


def looks_like_c3d(head: bytes) -> bool:
    """C3D: byte 2 is 0x50 (the header key), byte 1 the parameter block number."""
    return len(head) >= 512 and head[1] == 0x50 and 1 <= head[0] <= 255


def check_size(path: Path) -> None:
    """Refuse a file shorter than its header declares (ezc3d silently reads truncated data).

    Header words (C3D manual): 2 = points, 3 = analog samples per frame, 4/5 = first/last frame,
    7-8 = scale (float; negative = float data), 9 = first data block; the processor type is
    byte 4 of the parameter section (84 Intel, 85 DEC, 86 MIPS/big-endian).
    """
    import struct

    size = path.stat().st_size
    with open(path, 'rb') as fh:
        head = fh.read(512)
        if len(head) < 512:
            raise FormatError(path, f'truncated: {size} bytes, shorter than the 512-byte header')
        fh.seek((head[0] - 1) * 512)
        phead = fh.read(4)
    if len(phead) < 4:
        raise FormatError(path, 'truncated: the parameter section is missing')
    proc = phead[3] - 83
    end = '>' if proc == 3 else '<'
    n_points, n_analog, first, last = struct.unpack(end + 'HHHH', head[2:10])
    data_start = struct.unpack(end + 'H', head[16:18])[0]
    negative = bool(head[13] & 0x80) if proc == 2 else struct.unpack(end + 'f', head[12:16])[0] < 0
    word = 4 if negative else 2
    frame_bytes = word * (4 * n_points + n_analog)
    n_frames = last - first + 1
    if data_start < 2 or n_frames <= 0 or frame_bytes == 0:
        return  # nothing declared (or > 65535 frames, where the header words wrap): trust ezc3d
    complete = (size - (data_start - 1) * 512) // frame_bytes
    if complete < n_frames:
        raise FormatError(path, f'truncated: the header declares {n_frames} frames, the data ends'
                          f' after {max(complete, 0)}', frame=first + max(complete, 0))


def check_parameters(path: Path) -> None:
    """Walk the parameter section and refuse structurally impossible records.

    ezc3d 1.7 can crash the interpreter (segmentation fault) on a corrupt parameter section,
    e.g. a dimension count of 190 (found by ``test_fuzz.py``), so each record is checked first
    (C3D user guide, "The parameter section"): name length 1..127 of printable characters; the
    int16 offset to the next record stays inside the section; group ids are unique; parameters
    have a data type of -1 (char), 1, 2 or 4 bytes and at most 7 dimensions; dimensions, data and
    the description (length byte + text) fit before the next record.  (A group's description
    length of 255 running past its record also crashed ezc3d.)

    Two things valid files do, which ezc3d reads and this check therefore accepts: parameters of a
    group that is never defined (c3d.org sample10 TYPE-2.C3D: MODEL_PARAMS in group 7; ezc3d
    leaves them out, and so does this reader), and a parameter section longer than the block
    count in its header says (sample15 FP1.C3D declares 3 blocks and fills the 5 up to the data
    start, header word 9): the section is taken to run up to the data start when that is later.
    """
    import struct

    with open(path, 'rb') as fh:
        head = fh.read(512)
        fh.seek((head[0] - 1) * 512)
        phead = fh.read(4)
        if len(phead) < 4:
            raise FormatError(path, 'truncated: the parameter section is missing')
        n_blocks = phead[2]
        end0 = '>' if phead[3] - 83 == 3 else '<'
        data_start = struct.unpack(end0 + 'H', head[16:18])[0]
        if data_start > head[0]:
            n_blocks = max(n_blocks, data_start - head[0])
        fh.seek((head[0] - 1) * 512)
        sec = fh.read(max(n_blocks, 1) * 512)
    if phead[3] - 83 not in (1, 2, 3):
        raise FormatError(path, f'unknown processor type {phead[3]} in the parameter header',
                          field='parameters')
    end = '>' if phead[3] - 83 == 3 else '<'
    size = len(sec)
    pos = 4
    groups: dict[int, str] = {}
    params: dict[tuple[int, str], tuple[int, bytes, bytes]] = {}  # (gid, name) -> type, dims, data
    while pos + 2 <= size:
        n = abs(struct.unpack('b', sec[pos:pos + 1])[0])
        gid = struct.unpack('b', sec[pos + 1:pos + 2])[0]
        if n == 0 or gid == 0:
            break  # end of the parameter records
        name_end = pos + 2 + n
        if name_end + 2 > size:
            raise FormatError(path, f'parameter record at byte {pos} runs past the section',
                              field='parameters')
        name = sec[pos + 2:name_end]
        if not all(0x20 < c < 0x7f for c in name):
            raise FormatError(path, f'parameter name at byte {pos} is not printable text',
                              field='parameters')
        off = struct.unpack(end + 'h', sec[name_end:name_end + 2])[0]
        nxt = name_end + off if off > 0 else size
        if off < 0 or nxt > size:
            raise FormatError(path, f"parameter '{name.decode()}': offset {off} leaves the"
                              ' parameter section', field='parameters')
        body = name_end + 2
        if gid < 0:
            if -gid in groups:
                raise FormatError(path, f"group '{name.decode()}' id {-gid} defined twice",
                                  field='parameters')
            groups[-gid] = name.decode().upper()
            need = body + 1 + (sec[body] if body < size else 0)  # description length + text
        else:
            if body + 2 > nxt:
                raise FormatError(path, f"parameter '{name.decode()}' record is too short",
                                  field=name.decode())
            typ = struct.unpack('b', sec[body:body + 1])[0]
            ndim = sec[body + 1]
            if typ not in (-1, 1, 2, 4) or ndim > 7:
                raise FormatError(path, f"parameter '{name.decode()}': data type {typ} /"
                                  f' {ndim} dimensions are invalid', field=name.decode())
            dims = sec[body + 2:body + 2 + ndim]
            count = 1
            for d in dims:
                count *= d
            desc_at = body + 2 + ndim + abs(typ) * count
            need = desc_at + 1 + (sec[desc_at] if desc_at < size else 0)
            params[(gid, name.decode().upper())] = (typ, dims, sec[body + 2 + ndim:desc_at])
        if need > nxt:
            raise FormatError(path, f"parameter '{name.decode()}': its data overruns the next"
                              ' record', field=name.decode())
        if off == 0:
            break
        pos = nxt
    # parameters of an undefined group: structurally checked above, otherwise ignored (ezc3d too)
    params = {key: val for key, val in params.items() if key[0] in groups}
    _check_semantics(path, end, head, groups, params)


def _check_semantics(path: Path, end: str, head: bytes, groups: dict[int, str],
                     params: dict[tuple[int, str], tuple[int, bytes, bytes]]) -> None:
    """Shapes ezc3d relies on (a scalar POINT:LABELS made it segfault, found by fuzzing)."""
    import struct

    by_name = {(groups[g], n): v for (g, n), v in params.items()}
    for (grp, name), (typ, dims, _) in by_name.items():
        if typ == -1 and len(dims) == 0:
            raise FormatError(path, 'character parameter without dimensions',
                              field=f'{grp}:{name}')
        if grp in ('POINT', 'ANALOG') and (name.startswith('LABELS') or name.startswith(
                'DESCRIPTIONS') or name == 'UNITS') and (typ != -1 or len(dims) not in (1, 2)):
            raise FormatError(path, f'must be a 1-D or 2-D character array (type {typ},'
                              f' {len(dims)} dimensions)', field=f'{grp}:{name}')

    def ints(grp: str, name: str) -> list[int] | None:
        entry = by_name.get((grp, name))
        if entry is None:
            return None
        typ, _, data = entry
        if typ not in (1, 2):
            raise FormatError(path, f'must be an integer parameter (type {typ})',
                              field=f'{grp}:{name}')
        fmt = 'b' if typ == 1 else 'h'
        return list(struct.unpack(end + fmt * (len(data) // typ), data))

    n_points = struct.unpack(end + 'H', head[2:4])[0]
    used = ints('POINT', 'USED')
    if used is not None and (len(used) != 1 or used[0] & 0xFFFF != n_points):
        raise FormatError(path, f'POINT:USED {used} disagrees with the header ({n_points} points)',
                          field='POINT:USED')
    a_used = ints('ANALOG', 'USED')
    if a_used:
        n_a = a_used[0] & 0xFFFF
        for name in ('SCALE', 'OFFSET'):
            entry = by_name.get(('ANALOG', name))
            if entry is not None and n_a:
                typ, dims, data = entry
                count = len(data) // max(abs(typ), 1)
                if count < n_a:
                    raise FormatError(path, f'{count} values for {n_a} analog channels',
                                      field=f'ANALOG:{name}')


def read_c3d(path: Path) -> RawRecording:
    """Read a C3D file with ezc3d; invalid samples (residual < 0 or all-zero) become NaN."""
    import ezc3d

    check_size(path)
    check_parameters(path)

    try:
        c3d = ezc3d.c3d(str(path), extract_forceplat_data=False)
    except Exception as exc:  # ezc3d raises RuntimeError/IndexError/... on corrupt files
        raise FormatError(path, f'not a readable C3D file ({type(exc).__name__}: {exc})') from None
    try:
        return _convert(path, c3d)
    except FormatError:
        raise
    except (KeyError, IndexError, TypeError, ValueError) as exc:
        raise FormatError(path, 'inconsistent C3D parameters'
                          f' ({type(exc).__name__}: {exc})') from None


def _convert(path: Path, c3d: Any) -> RawRecording:
    params = c3d['parameters']
    header = c3d['header']
    rate = float(header['points']['frame_rate'])
    if not np.isfinite(rate) or rate <= 0:
        raise FormatError(path, f'point rate {rate} is not positive', field='POINT:RATE')
    points = np.asarray(c3d['data']['points'], dtype=float)
    if points.ndim != 3 or points.shape[2] == 0:
        raise FormatError(path, 'no point frames (empty file)')
    labels = list(_values(params, 'POINT', 'LABELS', []) or [])
    for extra in ('LABELS2', 'LABELS3', 'LABELS4'):
        labels += list(_values(params, 'POINT', extra, []) or [])
    n_points = points.shape[1]
    if len(labels) < n_points:
        labels += [f'*{i}' for i in range(len(labels), n_points)]
    residuals = c3d['data'].get('meta_points', {}).get('residuals')
    xyz = points[:3].transpose(1, 2, 0)  # (points, frames, 3)
    if residuals is not None and np.shape(residuals)[-1] == xyz.shape[1]:
        res = np.asarray(residuals, dtype=float).reshape(-1, xyz.shape[1])[:n_points]
        xyz = np.where((res < 0)[:, :, None], np.nan, xyz)
    zero = np.all(xyz == 0.0, axis=2)
    xyz = np.where(zero[:, :, None], np.nan, xyz)

    output_labels: set[str] = set()
    for grp in _OUTPUT_GROUPS:
        for lab in _values(params, 'POINT', grp, []) or []:
            output_labels.add(str(lab).strip())
    units = _values(params, 'POINT', 'UNITS', ['mm']) or ['mm']
    scale = length_scale(str(units[0]) if len(units) else 'mm', path, 'POINT:UNITS')

    markers: dict[str, np.ndarray] = {}
    outputs: dict[str, np.ndarray] = {}
    for i in range(n_points):
        lab = str(labels[i]).strip()
        if not lab or lab.startswith('*'):
            continue  # unlabelled trajectories
        if lab in output_labels:
            # model outputs: zeros are genuine values, keep them (only residual<0 is missing)
            arr = points[:3, i, :].T.copy()
            if residuals is not None:
                arr[np.asarray(residuals).reshape(-1, xyz.shape[1])[i] < 0] = np.nan
            outputs[lab] = arr
        elif lab not in markers:
            markers[lab] = xyz[i]

    subject: dict[str, float] = {}
    if 'PROCESSING' in params:
        for key, entry in params['PROCESSING'].items():
            if key == '__METADATA__':
                continue
            val = np.asarray(entry.get('value', []))
            if val.size >= 1 and np.issubdtype(val.dtype, np.number):
                subject[key] = float(val.ravel()[0])

    events: list[RawEvent] = []
    used = 0
    if 'EVENT' in params:
        used = int(np.ravel(_values(params, 'EVENT', 'USED', [0]) or [0])[0])
    if used > 0:
        ctx = list(_values(params, 'EVENT', 'CONTEXTS', []))
        lab = list(_values(params, 'EVENT', 'LABELS', []))
        times = np.asarray(_values(params, 'EVENT', 'TIMES', np.zeros((2, 0))), dtype=float)
        if times.ndim == 1:
            times = times.reshape(2, -1) if times.size % 2 == 0 else times.reshape(1, -1)
        for k in range(min(used, len(ctx), len(lab), times.shape[-1])):
            t = times[-1, k] + (60.0 * times[0, k] if times.shape[0] > 1 else 0.0)
            events.append(RawEvent(context=str(ctx[k]).strip(), label=str(lab[k]).strip(),
                                   time_s=float(t)))

    analogs: dict[str, np.ndarray] = {}
    a = np.asarray(c3d['data']['analogs'], dtype=float)
    a_labels = list(_values(params, 'ANALOG', 'LABELS', []) or [])
    if a.ndim == 3 and a.shape[1] > 0:
        for j in range(a.shape[1]):
            name = str(a_labels[j]).strip() if j < len(a_labels) else f'analog{j}'
            analogs[name] = a[0, j, :]
    a_rate = float(header['analogs']['frame_rate']) if a.ndim == 3 and a.shape[1] > 0 else None

    up_axis = None
    y_screen = _values(params, 'POINT', 'Y_SCREEN', None)
    if y_screen:
        s = str(y_screen[0]).strip().upper()
        if len(s) == 2 and s[1] in 'XYZ':
            up_axis = 'XYZ'.index(s[1])
    subj_names = _values(params, 'SUBJECTS', 'NAMES', None)
    return RawRecording(
        path=path, fmt='c3d', rate_hz=rate, first_frame=int(header['points']['first_frame']) + 1,
        markers=markers, marker_scale_to_m=scale, model_outputs=outputs, analogs=analogs,
        analog_rate_hz=a_rate, subject=subject, events=events, up_axis=up_axis,
        subject_name=str(subj_names[0]) if subj_names else None)
