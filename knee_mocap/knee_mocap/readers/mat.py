"""MATLAB .mat marker recordings (``scipy.io.loadmat``; v4-v7.2 files).

Two layouts are understood:

1. The thesis layout (appendix code: ``load('data.mat')`` then ``Data(i, 86*3-2)``): a numeric
   ``Data`` matrix of frames x 3*markers; marker *k* (1-based) is columns ``3k-2 .. 3k``.  The
   file has no names, so the caller gives ``marker_index`` (label -> k), and ``rate_hz`` unless a
   scalar ``Rate``/``FrameRate``/``rate_hz``/``fs`` variable is stored.
2. A struct with marker names and data: fields ``Labels`` (or ``labels``/``names``/
   ``MarkerNames``) and ``Data`` (frames x markers x 3, frames x 3*markers or 3 x markers x
   frames), optional ``Rate``/``FrameRate`` and ``Units``; or a struct whose fields are markers
   (each frames x 3), e.g. ``Markers.LASI``.
3. The MoCap Toolbox's structure (Burger & Toiviainen 2013: ``mcread`` output): ``type``
   ``'MoCap data'``, ``filename``, ``nFrames``, ``nCameras``, ``nMarkers``, ``freq`` (the frame
   rate), ``nAnalog``, ``anaFreq``, ``timederOrder``, ``markerName`` (cell array),
   ``data`` (nFrames x 3*nMarkers), ``analogdata``, ``other``.  A file may hold several; the one
   to read is picked by its variable name (``trial``), and a file with several and no ``trial``
   is refused with their names listed.

Units default to millimetres (Vicon's export and the MoCap Toolbox's); pass ``units`` to
override.
"""
from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from knee_mocap.errors import FormatError, MarkerError
from knee_mocap.readers.base import RawRecording, length_scale

RATE_KEYS = ('Rate', 'rate', 'FrameRate', 'frame_rate', 'rate_hz', 'fs', 'Fs', 'freq')
LABEL_KEYS = ('Labels', 'labels', 'Names', 'names', 'MarkerNames', 'marker_names', 'markerName')
DATA_KEYS = ('Data', 'data', 'Markers', 'markers', 'Trajectories', 'trajectories')
UNIT_KEYS = ('Units', 'units', 'Unit', 'unit')


def _scalar(v: Any) -> float | None:
    a = np.asarray(v)
    if a.dtype.kind in 'fiu' and a.size == 1:
        return float(a.ravel()[0])
    return None


def _string(v: Any) -> str | None:
    a = np.asarray(v)
    if a.dtype.kind == 'U' and a.size == 1:
        return str(a.ravel()[0])
    return None


def _strings(v: Any) -> list[str] | None:
    a = np.asarray(v, dtype=object).ravel()
    out = []
    for item in a:
        s = _string(item) if not isinstance(item, str) else item
        if s is None:
            return None
        out.append(s.strip())
    return out


def _fields(obj: Any) -> dict[str, object] | None:
    """A MATLAB struct (loaded with squeeze_me) as a dict, else None."""
    names = getattr(getattr(obj, 'dtype', None), 'names', None)
    if names is None:
        return None
    rec = obj if np.ndim(obj) == 0 else np.asarray(obj).ravel()[0]
    out = {}
    for n in names:
        v = rec[n]
        while isinstance(v, np.ndarray) and v.dtype == object and v.ndim == 0:
            v = v.item()
        out[n] = v
    return out


#: ``type`` of a MoCap Toolbox marker structure (``mcread``); its other types are not markers.
MOCAP_TOOLBOX_TYPE = 'MoCap data'


def read_mat(path: Path, marker_index: Mapping[str, int] | None = None,
             rate_hz: float | None = None, units: str | None = None,
             trial: str | None = None) -> RawRecording:
    from scipy.io import loadmat

    from knee_mocap.readers.mat5_check import check_mat5

    check_mat5(path, path.read_bytes())  # loadmat can segfault on corrupt files
    try:
        content = loadmat(str(path), squeeze_me=True, mat_dtype=False)
    except NotImplementedError:
        raise FormatError(path, 'MATLAB v7.3 (HDF5) files are not supported;'
                          ' save with -v7') from None
    except Exception as exc:  # scipy raises ValueError/TypeError/OSError... on corrupt files
        raise FormatError(path, 'not a readable .mat file'
                          f' ({type(exc).__name__}: {exc})') from None
    variables = {k: v for k, v in content.items() if not k.startswith('__')}
    if not variables:
        raise FormatError(path, 'no variables in the .mat file')
    stored_rate = next((_scalar(variables[k]) for k in RATE_KEYS if k in variables), None)
    stored_units = next((_string(variables[k]) for k in UNIT_KEYS if k in variables), None)
    markers: dict[str, np.ndarray] | None = None
    structs: dict[str, tuple[dict[str, object], dict[str, np.ndarray]]] = {}
    for name, value in variables.items():
        fields = _fields(value)
        found = _from_struct(path, name, fields) if fields is not None else None
        if fields is not None and found is not None:
            structs[name] = (fields, found)
    if trial is not None and trial not in structs:
        raise FormatError(path, f"no marker structure '{trial}' in the file (structures:"
                          f" {', '.join(structs) or 'none'})", field='trial')
    if trial is None and len(structs) > 1:
        raise FormatError(path, f"{len(structs)} marker structures in the file"
                          f" ({', '.join(structs)}): pick one with --trial NAME", field='trial')
    if structs:
        trial = trial if trial is not None else next(iter(structs))
        fields, markers = structs[trial]
        stored_rate = next((_scalar(fields[k]) for k in RATE_KEYS if k in fields), stored_rate)
        stored_units = next((_string(fields[k]) for k in UNIT_KEYS if k in fields),
                            stored_units)
    if markers is None:
        key = next((k for k in DATA_KEYS if k in variables), None)
        if key is None:
            raise FormatError(path, "no 'Data' matrix and no marker struct in the .mat file",
                              field='Data')
        if not marker_index:
            raise FormatError(path, f"'{key}' has no marker names: give a marker index map"
                              " (label -> 1-based marker number, e.g. RKNE: 86)", field=key)
        markers = _from_matrix(path, key, variables[key], marker_index)
    rate = rate_hz if rate_hz is not None else stored_rate
    if rate is None:
        raise FormatError(path, 'no frame rate stored in the .mat file (no Rate, FrameRate or'
                          ' freq): give rate_hz (--rate)', field='Rate')
    scale = length_scale(units or stored_units or 'mm', path, 'Units')
    return RawRecording(path=path, fmt='mat', rate_hz=float(rate), first_frame=1,
                        markers=markers, marker_scale_to_m=scale,
                        trial=trial if len(structs) > 1 else None)


def _numeric(path: Path, key: str, value: Any) -> np.ndarray:
    a = np.asarray(value)
    if a.dtype.kind not in 'fiu':
        raise FormatError(path, f'is not a numeric array (dtype {a.dtype})', field=key)
    return a.astype(float)


def _from_matrix(path: Path, key: str, value: Any, marker_index: Mapping[str, int]
                 ) -> dict[str, np.ndarray]:
    data = _numeric(path, key, value)
    if data.ndim != 2 or data.shape[1] % 3 != 0:
        raise FormatError(path, f'shape {data.shape} is not frames x 3*markers', field=key)
    n_markers = data.shape[1] // 3
    out: dict[str, np.ndarray] = {}
    for label, k in marker_index.items():
        if not isinstance(k, (int, np.integer)) or not 1 <= int(k) <= n_markers:
            raise MarkerError(path, f'index {k!r} outside 1..{n_markers} (the {key} matrix has'
                              f' {data.shape[1]} columns)', marker=label)
        out[label] = data[:, 3 * int(k) - 3: 3 * int(k)].copy()
    return out


def _from_struct(path: Path, name: str, fields: dict[str, object]) -> dict[str, np.ndarray] | None:
    kind = _string(fields.get('type')) if 'type' in fields else None
    if kind is not None and 'markerName' in fields and kind != MOCAP_TOOLBOX_TYPE:
        return None   # a MoCap Toolbox structure of another kind (norm, segm, joint angles)
    if kind == MOCAP_TOOLBOX_TYPE:
        _check_toolbox(path, name, fields)
    lab_key = next((k for k in LABEL_KEYS if k in fields), None)
    dat_key = next((k for k in DATA_KEYS if k in fields), None)
    if lab_key and dat_key:
        labels = _strings(fields[lab_key])
        if labels is None:
            raise FormatError(path, 'marker names are not strings', field=f'{name}.{lab_key}')
        data = _numeric(path, f'{name}.{dat_key}', fields[dat_key])
        m = len(labels)
        if data.ndim == 3 and data.shape[1] == m and data.shape[2] == 3:
            arr = data  # frames x markers x 3
        elif data.ndim == 3 and data.shape[0] == 3 and data.shape[1] == m:
            arr = data.transpose(2, 1, 0)  # 3 x markers x frames
        elif data.ndim == 2 and data.shape[1] == 3 * m:
            arr = data.reshape(data.shape[0], m, 3)
        elif data.ndim == 2 and m == 1 and data.shape[1] == 3:
            arr = data[:, None, :]
        else:
            raise FormatError(path, f'shape {data.shape} does not fit {m} marker names',
                              field=f'{name}.{dat_key}')
        return {lab: arr[:, k, :].copy() for k, lab in enumerate(labels)}
    # struct of markers: every numeric field that is frames x 3
    arrays = {k: np.asarray(v) for k, v in fields.items()}
    mk = {k: a.astype(float) for k, a in arrays.items()
          if a.dtype.kind in 'fiu' and a.ndim == 2 and a.shape[1] == 3 and a.shape[0] > 3}
    if len(mk) >= 1:
        n = {a.shape[0] for a in mk.values()}
        if len(n) != 1:
            raise FormatError(path, f'marker fields have different frame counts {sorted(n)}',
                              field=name)
        return mk
    return None


def _check_toolbox(path: Path, name: str, fields: dict[str, object]) -> None:
    """A MoCap Toolbox structure's counts agree with its data (error names the field)."""
    for key in ('markerName', 'data', 'freq'):
        if key not in fields:
            raise FormatError(path, 'MoCap Toolbox structure without this field',
                              field=f'{name}.{key}')
    labels = _strings(fields['markerName'])
    if labels is None:
        raise FormatError(path, 'marker names are not strings', field=f'{name}.markerName')
    data = np.asarray(fields['data'])
    n_markers = _scalar(fields.get('nMarkers'))
    if n_markers is not None and int(n_markers) != len(labels):
        raise FormatError(path, f'nMarkers = {n_markers:g} but markerName has {len(labels)}'
                          ' names', field=f'{name}.nMarkers')
    n_frames = _scalar(fields.get('nFrames'))
    if n_frames is not None and data.ndim == 2 and int(n_frames) != data.shape[0]:
        raise FormatError(path, f'nFrames = {n_frames:g} but data has {data.shape[0]} rows',
                          field=f'{name}.nFrames')
