"""C3D read from its documented layout, header first: the second path beside ezc3d.

ezc3d 1.7 cannot read the MIPS/SGI processor format (big-endian IEEE), and it stops on files that
other C3D software reads: a parameter section that runs into the data section (c3d.org sample18),
no parameters at all (sample20: ezc3d returns no points), ANALOG:OFFSET stored as floats
(sample13), a parameter section it calls "not standard" (sample22).  This module reads those from
the layout in the C3D user guide (c3d.org, "The C3D file format"), the way BTK (the
Biomechanical ToolKit, the reference C3D library) does:

- the **header** (block 1) locates and sizes the data: point count (word 2), analog samples per
  frame (3), first/last frame (4/5), scale (7-8; negative = float data), first data block (9),
  analog samples per channel per frame (10), point rate (11-12).  Where a parameter says
  otherwise the header wins, as in BTK (POINT:SCALE, POINT:RATE; POINT:DATA_START, POINT:RATE
  and POINT:SCALE only fill a header field that is zero), except that POINT:USED / ANALOG:USED
  give the counts when only they make the data fill the file (the MotionMonitor, sample24, writes
  the channel count into word 3).  TRIAL:ACTUAL_START_FIELD / ACTUAL_END_FIELD (two 16-bit
  words each) give the frame range beyond 65535 frames.
- the **parameter section** is walked record by record; a record that is damaged (impossible
  type or dimension count, data running past its record or into the data section) is left out
  and the walk goes on through its offset to the next record; the walk stops where the offset
  chain breaks or reaches the data section.  What was left out is reported in ``notes``.
  Parameters of a group that is never defined are ignored (as ezc3d and BTK do).
- processor types: Intel (84, little-endian IEEE), DEC (85, little-endian, VAX F-floating
  floats) and MIPS/SGI (86, big-endian IEEE); 1-3 (the type written without the +83) as BTK.

Why not the ``c3d`` package from PyPI (0.6.0): its ``Reader`` asserts that the header and the
parameters agree (POINT:SCALE, ANALOG counts), so it refuses c3d.org sample06 MACsample.c3d,
sample15 FP1/FP2.C3D and sample24; it raises on the damaged parameter section of sample18 and on
Nexus files with a duplicated BODYMASS parameter.  The rules above are the few that the header
and the user guide make necessary.

The result has the layout of ezc3d's dictionary (``parameters`` -> group -> name -> ``value``;
``header``; ``data`` points (4, n, frames), analogs (1, channels, samples) and residuals), so
``knee_mocap.readers.c3d`` converts both the same way.  Pure Python and numpy: no input can crash
the interpreter; every loop advances through a bounded buffer.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from knee_mocap.errors import FormatError

INTEL, DEC, MIPS = 1, 2, 3


class TruncatedError(FormatError):
    """The file ends before the data the header declares."""

PROCESSOR_NAMES = {INTEL: 'Intel', DEC: 'DEC', MIPS: 'MIPS/SGI'}


def processor_type(byte: int) -> int | None:
    """Processor type (1 Intel, 2 DEC, 3 MIPS) from byte 4 of the parameter section, or None."""
    if 84 <= byte <= 86:
        return byte - 83
    if 1 <= byte <= 3:  # written without the +83 (BTK reads these too)
        return byte
    return None


def dec_to_float(raw: np.ndarray) -> np.ndarray:
    """VAX F-floating (C3D 'DEC' format) 32-bit words, read as little-endian uint32, to floats.

    The two 16-bit halves are swapped with respect to IEEE; the value is
    ``(-1)^s * (0.5 + m / 2^24) * 2^(e - 128)`` and an exponent of 0 means 0.
    """
    u = np.asarray(raw, dtype=np.uint32)
    w = ((u & 0xFFFF) << 16) | (u >> 16)
    sign = np.where(w >> 31, -1.0, 1.0)
    exp = ((w >> 23) & 0xFF).astype(np.int64)
    mant = (w & 0x7FFFFF).astype(np.float64)
    val = sign * np.ldexp(1.0 + mant / 8388608.0, (exp - 129).astype(np.int32))
    return np.where(exp == 0, 0.0, val)


@dataclass(frozen=True)
class _Format:
    proc: int

    @property
    def end(self) -> str:
        return '>' if self.proc == MIPS else '<'

    def ints(self, data: bytes, size: int) -> np.ndarray:
        dt = {1: 'i1', 2: self.end + 'i2'}[size]
        return np.frombuffer(data, dtype=dt, count=len(data) // size).astype(np.int64)

    def floats(self, data: bytes) -> np.ndarray:
        n = len(data) // 4
        if self.proc == DEC:
            return dec_to_float(np.frombuffer(data, dtype='<u4', count=n))
        return np.frombuffer(data, dtype=self.end + 'f4', count=n).astype(np.float64)

    def u16(self, data: bytes, at: int) -> int:
        return int(struct.unpack_from(self.end + 'H', data, at)[0])

    def f32(self, data: bytes, at: int) -> float:
        return float(self.floats(data[at:at + 4])[0])


@dataclass
class _Param:
    typ: int
    dims: tuple[int, ...]
    data: bytes

    def value(self, fmt: _Format) -> list[str] | np.ndarray:
        """As ezc3d gives it: a list of strings, or an array in the C3D (first-fastest) order."""
        if self.typ == -1:
            text = self.data.decode('latin-1')
            if len(self.dims) <= 1:
                return [text.strip(' \x00')]
            width, count = self.dims[0], int(np.prod(self.dims[1:]))
            return [text[i * width:(i + 1) * width].strip(' \x00') for i in range(count)]
        arr = fmt.floats(self.data) if self.typ == 4 else fmt.ints(self.data, self.typ)
        if len(self.dims) >= 2:
            return arr.reshape(self.dims, order='F')
        return arr


def _walk_parameters(sec: bytes, fmt: _Format, notes: list[str]
                     ) -> tuple[dict[int, str], list[tuple[int, str, _Param]]]:
    """Group names by id and (group id, name, parameter) records of one parameter section."""
    groups: dict[int, str] = {}
    params: list[tuple[int, str, _Param]] = []
    size = len(sec)
    pos = 4
    while pos + 2 <= size:
        n = abs(struct.unpack_from('b', sec, pos)[0])
        gid = struct.unpack_from('b', sec, pos + 1)[0]
        if n == 0 or gid == 0:
            break  # the end of the parameter records
        name_end = pos + 2 + n
        if name_end + 2 > size:
            notes.append(f'parameter section ends inside a record at byte {pos}')
            break
        name = sec[pos + 2:name_end].decode('latin-1').strip()
        off = fmt.u16(sec, name_end)  # unsigned, as BTK reads it
        body = name_end + 2
        nxt = name_end + off if off else size
        end = min(nxt, size)
        if gid < 0:
            desc = sec[body] if body < end else 0
            if -gid in groups:
                notes.append(f"group '{name}' id {-gid} defined twice: the first kept")
            elif body + 1 + desc > end:
                notes.append(f"group '{name}' left out: its record is damaged")
            else:
                groups[-gid] = name.upper()
        else:
            par = _parse_record(sec, body, end)
            if par is None:
                where = groups.get(gid, f'group {gid}')
                notes.append(f"parameter '{where}:{name}' left out: its record is damaged")
            else:
                params.append((gid, name, par))
        if off == 0:
            break
        if nxt >= size:
            if off > 2:
                notes.append(f"the offset after '{name}' points past the parameter section:"
                             ' the parameters end there')
            break
        pos = nxt
    return groups, params


def _parse_record(sec: bytes, body: int, end: int) -> _Param | None:
    if body + 2 > end:
        return None
    typ = struct.unpack_from('b', sec, body)[0]
    ndim = sec[body + 1]
    if typ not in (-1, 1, 2, 4) or ndim > 7 or body + 2 + ndim > end:
        return None
    dims = tuple(sec[body + 2:body + 2 + ndim])
    count = int(np.prod(dims)) if dims else 1
    start = body + 2 + ndim
    stop = start + abs(typ) * count
    if stop > end:
        return None
    return _Param(typ, dims, sec[start:stop])


@dataclass
class Plan:
    """Where and how the data of one C3D file lie (header first), and its parameters."""

    path: Path
    fmt: _Format
    params: dict[str, dict[str, dict[str, Any]]]
    n_points: int
    n_frames: int
    first_frame: int  # 1-based, as the header stores it
    n_channels: int
    per_frame: int  # analog samples per channel per point frame
    scale: float  # negative: float data
    rate: float
    data_start: int  # 1-based block
    notes: list[str] = field(default_factory=list)

    @property
    def processor(self) -> int:
        return self.fmt.proc

    def header(self) -> dict[str, Any]:
        """ezc3d's ``header`` layout (0-based frame numbers)."""
        first = self.first_frame - 1
        return {'points': {'size': self.n_points, 'frame_rate': self.rate, 'first_frame': first,
                           'last_frame': first + self.n_frames - 1},
                'analogs': {'size': self.n_channels, 'frame_rate': self.rate * self.per_frame,
                            'first_frame': first * self.per_frame,
                            'last_frame': (first + self.n_frames) * self.per_frame - 1}}


def _scalar(params: dict[str, dict[str, dict[str, Any]]], grp: str, name: str) -> float | None:
    val = params.get(grp, {}).get(name, {}).get('value')
    if isinstance(val, np.ndarray) and val.size and np.isfinite(val.ravel()[0]):
        return float(val.ravel()[0])
    return None


def plan_layout(path: Path) -> Plan:
    """Header, parameters and data layout of ``path``; :class:`FormatError` where they cannot
    locate the data (one line)."""
    size = path.stat().st_size
    with open(path, 'rb') as fh:
        head = fh.read(512)
        if len(head) < 512 or head[1] != 0x50:
            raise FormatError(path, 'not a C3D file (no header key in block 1)')
        pblock = head[0]
        if pblock < 2:
            raise FormatError(path, f'parameter section at block {pblock}: no header to locate'
                              ' the data (a parameter template, not a recording)')
        fh.seek((pblock - 1) * 512)
        phead = fh.read(4)
        if len(phead) < 4:
            raise TruncatedError(path, 'truncated: the parameter section is missing')
        proc = processor_type(phead[3])
        if proc is None:
            raise FormatError(path, f'unknown processor type {phead[3]} in the parameter header',
                              field='parameters')
        fmt = _Format(proc)
        data_start = fmt.u16(head, 16)
        # the parameter section runs up to the data (BTK: records may point past the block count
        # of the parameter header, never into the data), and 255 blocks at most (a byte counts
        # them)
        n_blocks = min(data_start - pblock, 255) if data_start > pblock else max(phead[2], 1)
        fh.seek((pblock - 1) * 512)
        sec = fh.read(512 * n_blocks)
    notes: list[str] = []
    groups, records = _walk_parameters(sec, fmt, notes)
    params: dict[str, dict[str, dict[str, Any]]] = {name: {} for name in groups.values()}
    orphans = 0
    for gid, name, par in records:
        if gid not in groups:
            orphans += 1
            continue
        group = params[groups[gid]]
        if name in group:
            notes.append(f"parameter '{groups[gid]}:{name}' defined twice: the first kept")
            continue
        group[name] = {'value': par.value(fmt), 'type': par.typ, 'dims': par.dims}
    if orphans:
        notes.append(f'{orphans} parameters of undefined groups ignored')
    for grp in ('POINT', 'ANALOG'):  # the label lists must be lists (a scalar crashed ezc3d)
        for name, entry in list(params.get(grp, {}).items()):
            if name.startswith(('LABELS', 'DESCRIPTIONS', 'UNITS')) and not (
                    entry['type'] == -1 and isinstance(entry['value'], list)
                    and (entry['dims'] or name == 'UNITS')):
                del params[grp][name]
                notes.append(f"parameter '{grp}:{name}' left out: not a list of text")

    n_points, n_words, first, last = (fmt.u16(head, 2 + 2 * k) for k in range(4))
    scale, per_frame, rate = fmt.f32(head, 12), fmt.u16(head, 18), fmt.f32(head, 20)
    if data_start == 0:
        data_start = int(_scalar(params, 'POINT', 'DATA_START') or 0) & 0xFFFF
    if data_start <= pblock:
        raise FormatError(path, f'the data start block {data_start} (header word 9, else'
                          ' POINT:DATA_START) is not after the parameter section'
                          f' (block {pblock})')
    rate = _header_or_param(path, params, 'RATE', rate, notes, positive=True)
    scale = _header_or_param(path, params, 'SCALE', scale, notes, positive=False)
    for key in ('ACTUAL_START_FIELD', 'ACTUAL_END_FIELD'):
        val = params.get('TRIAL', {}).get(key, {}).get('value')
        if isinstance(val, np.ndarray) and val.size >= 2 and val.dtype.kind == 'i':
            full = (int(val.ravel()[0]) & 0xFFFF) | ((int(val.ravel()[1]) & 0xFFFF) << 16)
            first, last = (full, last) if key == 'ACTUAL_START_FIELD' else (first, full)
    n_frames = last - first + 1
    if n_frames <= 0:
        raise FormatError(path, f'the header declares no frames (first {first}, last {last})')
    per_frame = per_frame or 1
    n_points, n_channels = _choose_layout(path, params, size - (data_start - 1) * 512,
                                          4 if scale < 0 else 2, n_frames, n_points, n_words,
                                          per_frame, notes)
    return Plan(path=path, fmt=fmt, params=params, n_points=n_points, n_frames=n_frames,
                first_frame=first, n_channels=n_channels, per_frame=per_frame, scale=scale,
                rate=rate, data_start=data_start, notes=notes)


def _header_or_param(path: Path, params: dict[str, dict[str, dict[str, Any]]], name: str,
                     header: float, notes: list[str], positive: bool) -> float:
    """The header's POINT rate or scale; the parameter's where the header's is unusable."""
    par = _scalar(params, 'POINT', name)
    usable = np.isfinite(header) and (header > 0 if positive else header != 0)
    if usable:
        if par is not None and abs(par - header) > 1e-6 * abs(header):
            notes.append(f'POINT:{name} {par:g} differs from the header ({header:g}): the'
                         ' header is used')
        return float(header)
    if par is None or not (par > 0 if positive else par != 0):
        raise FormatError(path, f'no point {name.lower()}: the header gives {header:g} and'
                          f' POINT:{name} {"none" if par is None else f"{par:g}"}',
                          field=f'POINT:{name}')
    return par


def _choose_layout(path: Path, params: dict[str, dict[str, dict[str, Any]]], data_bytes: int,
                   word: int, n_frames: int, n_points: int, n_words: int, per_frame: int,
                   notes: list[str]) -> tuple[int, int]:
    """(points, analog channels) per frame: the header's, unless only POINT:USED / ANALOG:USED
    make the data fill the file (the MotionMonitor, c3d.org sample24, writes the channel count
    into header word 3, the total number of analog samples per frame)."""
    points = [n_points]
    used = _scalar(params, 'POINT', 'USED')
    if used is not None and 0 <= int(used) & 0xFFFF != n_points:
        points.append(int(used) & 0xFFFF)
    channels = [n_words // per_frame] if n_words % per_frame == 0 else []
    if not channels:
        notes.append(f'header word 3 ({n_words} analog samples per frame) is not a multiple of'
                     f' word 10 ({per_frame} per channel)')
    a_used = _scalar(params, 'ANALOG', 'USED')
    if a_used is not None and int(a_used) & 0xFFFF not in channels:
        channels.append(int(a_used) & 0xFFFF)
    if not channels:
        raise FormatError(path, f'{n_words} analog samples per frame (header word 3) are not a'
                          f' multiple of {per_frame} per channel (word 10), and no ANALOG:USED')
    cands = [(p, c) for p in points for c in channels]

    def need(cand: tuple[int, int]) -> int:
        return n_frames * word * (4 * cand[0] + cand[1] * per_frame)

    fits = [c for c in cands if need(c) <= data_bytes]
    if not fits:
        frame = word * (4 * cands[0][0] + cands[0][1] * per_frame)
        raise TruncatedError(path, f'truncated: the header declares {n_frames} frames, the data'
                             f' ends after {max(data_bytes, 0) // max(frame, 1)}')
    exact = [c for c in fits if data_bytes - need(c) < 512]
    choice = (exact or fits)[0]
    if choice != cands[0]:
        notes.append(f'{choice[0]} points and {choice[1]} analog channels (the parameters) fill'
                     f' the data section; the header says {cands[0][0]} and {cands[0][1]}')
    return choice


def read_data(plan: Plan) -> dict[str, Any]:
    """The file's content in ezc3d's dictionary layout (``parameters``, ``header``, ``data``)."""
    fmt, n_points, n_frames = plan.fmt, plan.n_points, plan.n_frames
    n_channels, per_frame = plan.n_channels, plan.per_frame
    is_float = plan.scale < 0
    word = 4 if is_float else 2
    n_words = 4 * n_points + n_channels * per_frame
    with open(plan.path, 'rb') as fh:
        fh.seek((plan.data_start - 1) * 512)
        raw = fh.read(n_frames * n_words * word)
    if len(raw) < n_frames * n_words * word:
        raise TruncatedError(plan.path, f'truncated: the header declares {n_frames} frames, the'
                             f' data ends after {len(raw) // max(n_words * word, 1)}')
    if is_float:
        words = fmt.floats(raw).reshape(n_frames, n_words)
    else:
        words = fmt.ints(raw, 2).reshape(n_frames, n_words).astype(np.float64)
    pts = words[:, :4 * n_points].reshape(n_frames, n_points, 4)
    xyz = pts[:, :, :3] * (1.0 if is_float else abs(plan.scale))
    fourth = pts[:, :, 3]
    invalid = ~np.isfinite(fourth) | (fourth < 0) | ~np.all(np.isfinite(xyz), axis=2)
    resid = np.where(invalid, -1.0,
                     (np.nan_to_num(fourth).astype(np.int64) & 0xFF) * abs(plan.scale))
    points = np.ones((4, n_points, n_frames))
    points[:3] = np.where(invalid[:, :, None], np.nan, xyz).transpose(2, 1, 0)  # as ezc3d
    analog = words[:, 4 * n_points:].reshape(n_frames * per_frame, n_channels)
    ana = plan.params.get('ANALOG', {})

    def per_channel(name: str, default: float) -> np.ndarray:
        val = ana.get(name, {}).get('value')
        out = np.full(n_channels, default)
        if isinstance(val, np.ndarray) and val.size:
            flat = val.ravel(order='F')[:n_channels].astype(np.float64)
            out[:flat.size] = np.where(np.isfinite(flat), flat, default)
        return out

    form = ana.get('FORMAT', {}).get('value')
    if not is_float and isinstance(form, list) and form and form[0].upper() == 'UNSIGNED':
        analog = np.where(analog < 0, analog + 65536.0, analog)
    gen = _scalar(plan.params, 'ANALOG', 'GEN_SCALE') or 1.0  # 0 would blank every channel
    analogs = (analog - per_channel('OFFSET', 0.0)) * per_channel('SCALE', 1.0) * gen
    return {'parameters': plan.params, 'header': plan.header(),
            'data': {'points': points, 'analogs': analogs.T[None, :, :],
                     'meta_points': {'residuals': resid.T[None, :, :]}}}
