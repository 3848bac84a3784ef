"""C3D reader: markers, model outputs (angles, forces ...), PROCESSING, EVENT, analogs.

Two paths read a C3D file (:func:`read_c3d_verbose` says which one did):

- **ezc3d**, the library, for Intel and DEC files.  In this process where the structural checks
  (:func:`check_parameters`) vouch for the parameter section; otherwise in a subprocess with a
  time and memory limit (:func:`ezc3d_isolated`), because ezc3d 1.7 can crash the interpreter on
  a corrupt parameter section: a crash there becomes a one-line reason, never a refusal by
  itself.
- the **header-first reader** (:mod:`knee_mocap.readers.c3d_layout`, pure Python, BTK's rules)
  for the MIPS/SGI format, which ezc3d lacks, and wherever ezc3d fails or reads a data layout
  other than the one the header and the file size give (c3d.org sample28: without ANALOG:RATE
  ezc3d ignores the 6 analog samples per frame the header declares and reads the points out of
  step; sample20, no parameters: ezc3d returns no points).

Both give ezc3d's dictionary layout, converted here the same way (:func:`_convert`).  A file is
refused only when neither path can read it; the one-line error says why each failed.
"""
from __future__ import annotations

import os
import pickle
import signal
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from knee_mocap.errors import FormatError
from knee_mocap.readers.base import RawEvent, RawRecording, length_scale
from knee_mocap.readers.c3d_layout import MIPS, Plan, TruncatedError, plan_layout, read_data

#: time limit (s) of an isolated ezc3d parse: the base plus this much per MB of file
EZC3D_TIMEOUT_S = 30.0
EZC3D_TIMEOUT_S_PER_MB = 2.0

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
    """Walk the parameter section; raise where it is not one ezc3d is known to read safely.

    ezc3d 1.7 can crash the interpreter (segmentation fault) on a corrupt parameter section,
    e.g. a dimension count of 190 (found by ``test_fuzz.py``), so each record is checked first
    (C3D user guide, "The parameter section").  A file that fails here is not refused by
    :func:`read_c3d`: ezc3d then runs in a subprocess, and the header-first reader after it.
    The checks: name length 1..127 of printable ASCII (spaces too: BTS writes 'Pelvis Width',
    c3d.org sample28); the
    int16 offset to the next record stays inside the section; group ids are unique; parameters
    have a data type of -1 (char), 1, 2 or 4 bytes and at most 7 dimensions; dimensions, data and
    the description (length byte + text) fit before the next record.  (A group's description
    length of 255 running past its record also crashed ezc3d.)  A description longer than 127
    characters is valid, but ezc3d reads its length byte as signed: on c3d.org sample22
    (BKIN's EXPERIMENT:SESSION, 163 characters) it then allocates memory for 15 s and fails.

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
        if not all(0x20 <= c < 0x7f for c in name):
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
            desc_at = body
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
        if desc_at < size and sec[desc_at] > 127:
            raise FormatError(path, f"'{name.decode()}': a description of {sec[desc_at]}"
                              ' characters (ezc3d 1.7 reads the length as negative)',
                              field=name.decode())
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


@dataclass
class C3DRead:
    """What :func:`read_c3d_verbose` read, with which path, and what it had to leave out."""

    raw: RawRecording
    reader: str  # 'ezc3d', 'ezc3d (isolated)' or 'header-first'
    notes: list[str] = field(default_factory=list)


def read_c3d(path: Path) -> RawRecording:
    """Read a C3D file; invalid samples (residual < 0 or all-zero) become NaN.  See the module
    docstring for the two paths; raises :class:`FormatError` (one line) if neither reads it."""
    return read_c3d_verbose(path).raw


def read_c3d_verbose(path: Path) -> C3DRead:
    """:func:`read_c3d`, saying which path read the file and why the other did not."""
    check_size(path)
    plan: Plan | None = None
    try:
        plan = plan_layout(path)
    except TruncatedError:
        raise  # the data the header declares are not all there: no reader can give them
    except FormatError as exc:
        plan_failed = _reason(path, exc)
    except (ValueError, IndexError, OverflowError) as exc:  # defensive: never a traceback
        plan_failed = f'{type(exc).__name__}: {exc}'
    tried: list[str] = []
    if plan is not None and plan.processor == MIPS:
        tried.append('ezc3d 1.7 does not read the MIPS/SGI processor format')
    else:
        try:
            check_parameters(path)
            safe = True
        except FormatError as exc:
            safe = False
            tried.append(f'structure check: {_reason(path, exc)}')
        content: Any = None
        try:
            content = _ezc3d_in_process(path) if safe else ezc3d_isolated(path)
        except FormatError as exc:
            why = _reason(path, exc)
            tried.append(why if why.startswith('ezc3d') else f'ezc3d: {why}')
        if content is not None:
            reader = 'ezc3d' if safe else 'ezc3d (isolated)'
            differs = _layout_difference(plan, content) if plan is not None else None
            if differs is None:
                try:
                    return C3DRead(_convert_checked(path, content), reader, tried)
                except FormatError as exc:
                    if plan is None:
                        raise
                    tried.append(f'ezc3d: {_reason(path, exc)}')
            else:
                tried.append(f'ezc3d read {differs}')
    if plan is None:
        raise FormatError(path, f'not a readable C3D file ({"; ".join(tried + [plan_failed])})')
    try:
        content = read_data(plan)
    except (ValueError, IndexError, OverflowError, MemoryError) as exc:
        if isinstance(exc, FormatError):
            raise
        raise FormatError(path, f'not a readable C3D file ({type(exc).__name__}: {exc})'
                          ) from None
    return C3DRead(_convert_checked(path, content), 'header-first', tried + plan.notes)


def _reason(path: Path, exc: FormatError) -> str:
    """The message of ``exc`` without the leading file name."""
    text, name = str(exc), str(path)
    return text[len(name):].lstrip(':, ') if text.startswith(name) else text


def _convert_checked(path: Path, content: Any) -> RawRecording:
    try:
        return _convert(path, content)
    except FormatError:
        raise
    except (KeyError, IndexError, TypeError, ValueError) as exc:
        raise FormatError(path, 'inconsistent C3D parameters'
                          f' ({type(exc).__name__}: {exc})') from None


def _layout_difference(plan: Plan, content: Any) -> str | None:
    """How ezc3d's data layout differs from the one the header and the file size give, or None."""
    points = np.shape(content['data']['points'])
    analogs = np.shape(content['data']['analogs'])
    n_pts = points[1] if len(points) == 3 else 0
    n_frames = points[2] if len(points) == 3 else 0
    n_ch = analogs[1] if len(analogs) == 3 else 0
    n_samples = analogs[2] if len(analogs) == 3 else 0
    if (n_pts, n_ch) == (plan.n_points, plan.n_channels) and (
            n_frames == plan.n_frames or n_pts == 0) and (
            n_ch == 0 or n_samples == plan.n_frames * plan.per_frame):
        return None
    return (f'{n_pts} points x {n_frames} frames and {n_ch} analog channels where the header'
            f' and the file size give {plan.n_points} x {plan.n_frames} and {plan.n_channels}')


def _ezc3d_in_process(path: Path) -> Any:
    import ezc3d

    try:
        return ezc3d.c3d(str(path), extract_forceplat_data=False)
    except Exception as exc:  # ezc3d raises RuntimeError/IndexError/... on corrupt files
        raise FormatError(path, f'{type(exc).__name__}: {exc}') from None


#: the isolated parse: ezc3d's dictionary as plain dicts, lists and arrays, pickled to argv[2]
_WORKER = r"""
import pickle, sys
from collections.abc import Mapping
try:
    import resource
    resource.setrlimit(resource.RLIMIT_AS, (int(sys.argv[3]), int(sys.argv[3])))
except (ImportError, ValueError, OSError):
    pass
import ezc3d


def plain(x):
    if isinstance(x, Mapping):
        return {k: plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [plain(v) for v in x]
    return x


try:
    c = ezc3d.c3d(sys.argv[1], extract_forceplat_data=False)
    data = c['data']
    out = ('ok', {'parameters': plain(c['parameters']), 'header': plain(c['header']),
                  'data': {'points': data['points'], 'analogs': data['analogs'],
                           'meta_points': {'residuals': data['meta_points']['residuals']}}})
except Exception as exc:
    out = ('error', f'{type(exc).__name__}: {exc}')
with open(sys.argv[2], 'wb') as fh:
    pickle.dump(out, fh)
"""


def ezc3d_isolated(path: Path, timeout_s: float | None = None) -> Any:
    """ezc3d's reading of ``path`` in a subprocess with a time and an address-space limit.

    Returns ezc3d's dictionary (as plain dicts); a crash, a time-out or an ezc3d error is a
    :class:`FormatError` whose one-line message says which.  Default limit:
    :data:`EZC3D_TIMEOUT_S` + :data:`EZC3D_TIMEOUT_S_PER_MB` per MB of file.
    """
    size = path.stat().st_size
    if timeout_s is None:
        timeout_s = EZC3D_TIMEOUT_S + EZC3D_TIMEOUT_S_PER_MB * size / 1e6
    memory = 2 ** 31 + 40 * size  # the data ezc3d builds, numpy's import, with room to spare
    env = dict(os.environ, OPENBLAS_NUM_THREADS='1', OMP_NUM_THREADS='1', MKL_NUM_THREADS='1')
    with tempfile.TemporaryDirectory(prefix='knee-ezc3d-') as tmp:
        out = Path(tmp) / 'out.pickle'
        try:
            proc = subprocess.run(
                [sys.executable, '-c', _WORKER, str(Path(path).resolve()), str(out),
                 str(memory)], cwd=tmp, env=env, stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, timeout=timeout_s,
                check=False)
        except subprocess.TimeoutExpired:
            raise FormatError(path, f'ezc3d did not finish within {timeout_s:.3g} s') from None
        except OSError as exc:
            raise FormatError(path, f'ezc3d subprocess could not start ({exc})') from None
        if proc.returncode < 0:
            try:
                name = signal.Signals(-proc.returncode).name
            except ValueError:
                name = f'signal {-proc.returncode}'
            raise FormatError(path, f'ezc3d crashed ({name}) in an isolated subprocess')
        if proc.returncode != 0 or not out.is_file():
            last = (proc.stderr or b'').decode(errors='replace').strip().splitlines()
            raise FormatError(path, f'ezc3d subprocess failed (exit {proc.returncode}'
                              f'{": " + last[-1] if last else ""})')
        with open(out, 'rb') as fh:
            status, content = pickle.load(fh)  # written by our own worker above
    if status != 'ok':
        raise FormatError(path, str(content))
    return content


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
    if not any(_values(params, 'POINT', name) is not None for name in ('LABELS', 'LABELS2')):
        # no labels at all (c3d.org sample20 has no parameters): BTK's names, kept as markers
        labels = [f'uname*{i + 1}' for i in range(n_points)]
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
