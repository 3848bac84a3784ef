"""Load a motion-capture recording (C3D, Vicon Nexus CSV, TRC, MATLAB .mat) into one shape.

``load_recording`` detects the format from the content, converts marker positions to metres,
matches labels case-insensitively (with aliases), treats zeros / NaN / missing samples as gaps,
fills gaps up to ``max_gap_s`` with a cubic spline (``scipy.interpolate.CubicSpline``) and marks
the frames of longer gaps invalid (they are reported in ``Recording.gaps``, never bridged).

Core module: no rclpy.  Units: SI (m, s); ``model_outputs`` keep the file's units (degrees for
angles), as Vicon writes them.
"""
from __future__ import annotations

from collections.abc import Iterator, Mapping, MutableMapping
from dataclasses import dataclass, field
from functools import lru_cache
from importlib.resources import files
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from scipy.interpolate import CubicSpline

from knee_mocap.errors import ConfigError, FormatError, MarkerError, RecordingError
from knee_mocap.events import GaitEvent
from knee_mocap.markersets import MarkerSet, SetMatch, recognise
from knee_mocap.readers.base import RawRecording

#: the walking sample shipped with the package (vicon-pig-walk, ``knee_mocap/data/``).
BUNDLED_RECORDING = 'PiG_Motion3_FF.c3d'


def bundled_recording() -> Path:
    """The walking sample shipped with the package (package data ``knee_mocap/data/``)."""
    res = files('knee_mocap') / 'data' / BUNDLED_RECORDING
    if res.is_file():
        return Path(str(res))
    # From the repository root with an editable install, 'knee_mocap' can resolve to the outer
    # folder as a namespace package; the data then sit beside this module.
    return Path(__file__).resolve().parent / 'data' / BUNDLED_RECORDING


FORMATS = ('auto', 'c3d', 'csv', 'trc', 'mat')

#: lab-frame marker arrays whose all three coordinates are exactly zero are gaps (Vicon writes
#: 0,0,0 for a missing sample); so are NaN samples and empty CSV fields.


def config_dir() -> Path:
    """The package's ``config/`` folder.

    The source tree's ``config/`` (editable install), else the ament share directory of a colcon
    install (``<prefix>/share/knee_mocap/config``, found through ``AMENT_PREFIX_PATH`` or as the
    prefix this module is installed under, ``<prefix>/lib/pythonX.Y/site-packages/knee_mocap``).
    """
    here = Path(__file__).resolve()
    src = here.parents[1] / 'config'
    if (src / 'mocap.yaml').is_file():
        return src
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
        try:
            shared = Path(get_package_share_directory('knee_mocap')) / 'config'
            if (shared / 'mocap.yaml').is_file():
                return shared
        except (PackageNotFoundError, OSError, ValueError):
            pass
    except ImportError:
        pass
    for parent in here.parents:
        cand = parent / 'share' / 'knee_mocap' / 'config'
        if (cand / 'mocap.yaml').is_file():
            return cand
    return src  # not found: opening config/mocap.yaml reports this path


@lru_cache(maxsize=None)
def load_defaults() -> dict[str, Any]:
    """``config/mocap.yaml`` (filter, gap and Plug-in Gait defaults)."""
    path = config_dir() / 'mocap.yaml'
    with open(path, encoding='utf-8') as fh:
        data = yaml.safe_load(fh)
    if not isinstance(data, dict):
        raise ConfigError(f'{path}: expected a mapping at the top level')
    return data


def read_config_yaml(path: str | Path) -> Any:
    """A user's YAML file (aliases, marker index, marker set); bad YAML is a one-line
    :class:`ConfigError` naming the file, a missing file the usual ``OSError``."""
    try:
        with open(path, encoding='utf-8') as fh:
            return yaml.safe_load(fh)
    except yaml.YAMLError as exc:
        raise ConfigError(f'{path}: not valid YAML ({exc.__class__.__name__})') from None


def load_aliases(path: str | Path | None = None) -> dict[str, str]:
    """Alias map ``other -> canonical`` from YAML (``aliases:`` mapping); default config file."""
    path = Path(path) if path is not None else config_dir() / 'aliases.yaml'
    data = read_config_yaml(path)
    table = data.get('aliases', data) if isinstance(data, dict) else None
    if not isinstance(table, dict) or not all(
            isinstance(k, str) and isinstance(v, str) for k, v in table.items()):
        raise ConfigError(f"{path}: field 'aliases' must map marker names to marker names")
    return {k: v for k, v in table.items()}


DEFAULT_MAX_GAP_S: float = float(load_defaults()['recording']['max_gap_s'])


class LabelDict(MutableMapping):
    """``dict[str, ndarray]`` whose keys match case-insensitively and through aliases."""

    def __init__(self, data: Mapping[str, np.ndarray] | None = None,
                 aliases: Mapping[str, str] | None = None, *, path: Path | None = None,
                 empty: tuple[str, ...] = ()) -> None:
        self._data: dict[str, np.ndarray] = {}
        self._fold: dict[str, str] = {}
        self._aliases = {k.casefold(): v.casefold() for k, v in (aliases or {}).items()}
        self._empty = {e.casefold(): e for e in empty}
        self._path = path
        for k, v in (data or {}).items():
            self[k] = v

    def resolve(self, key: str) -> str | None:
        """The stored label that ``key`` means, or None."""
        fk = key.casefold()
        if fk in self._fold:
            return self._fold[fk]
        seen = {fk}
        while fk in self._aliases and self._aliases[fk] not in seen:
            fk = self._aliases[fk]
            seen.add(fk)
            if fk in self._fold:
                return self._fold[fk]
        # reverse aliases: the file uses the alias spelling, the caller the canonical one
        for alias, canon in self._aliases.items():
            if canon == key.casefold() and alias in self._fold:
                return self._fold[alias]
        return None

    def __getitem__(self, key: str) -> np.ndarray:
        real = self.resolve(key)
        if real is None:
            if key.casefold() in self._empty:
                raise MarkerError(self._path, 'all samples are missing (NaN/zero): no valid frame',
                                  marker=self._empty[key.casefold()])
            raise MarkerError(self._path, 'unknown marker (labels are matched case-insensitively;'
                              ' add an alias if the file spells it differently)', marker=key)
        return self._data[real]

    def __setitem__(self, key: str, value: np.ndarray) -> None:
        old = self._fold.get(key.casefold())
        if old is not None and old != key:
            del self._data[old]
        self._fold[key.casefold()] = key
        self._data[key] = value

    def __delitem__(self, key: str) -> None:
        real = self.resolve(key)
        if real is None:
            raise KeyError(key)
        del self._data[real]
        del self._fold[real.casefold()]

    def __contains__(self, key: object) -> bool:
        return isinstance(key, str) and self.resolve(key) is not None

    def __iter__(self) -> Iterator[str]:
        return iter(self._data)

    def __len__(self) -> int:
        return len(self._data)

    def __repr__(self) -> str:
        return f'LabelDict({list(self._data)})'


@dataclass(frozen=True)
class Gap:
    """A run of missing samples of one marker: frames ``start``..``stop-1`` (0-based indices)."""

    marker: str
    start: int
    stop: int
    duration_s: float
    filled: bool


@dataclass
class Recording:
    """A marker recording in SI units, lab frame, with gaps filled or flagged.

    ``time_s`` starts at 0 at the first stored frame (``start_time_s`` is that frame's time on the
    file's clock; Vicon numbers frames from 1 so ``start_time_s = (first_frame - 1) / rate_hz``).
    ``events`` are the events stored in the file, on the same clock as ``time_s``.
    """

    path: Path
    fmt: str
    rate_hz: float
    time_s: np.ndarray
    markers: LabelDict
    valid: np.ndarray
    first_frame: int = 1
    start_time_s: float = 0.0
    analogs: dict[str, np.ndarray] = field(default_factory=dict)
    analog_rate_hz: float | None = None
    subject: dict[str, float] = field(default_factory=dict)
    subject_name: str | None = None
    events: list[GaitEvent] = field(default_factory=list)
    model_outputs: LabelDict = field(default_factory=LabelDict)
    gaps: list[Gap] = field(default_factory=list)
    empty_markers: tuple[str, ...] = ()
    up_axis: int = 2
    max_gap_s: float = DEFAULT_MAX_GAP_S
    #: the marker set recognised from the labels (or given), whose landmarks ``markers`` also
    #: answers to under their canonical labels (``LKNE``, ``RANM`` ...); None if none matched
    marker_set: SetMatch | None = None
    #: the structure read from a file holding several (MoCap Toolbox ``.mat``), else None
    trial: str | None = None

    @property
    def n_frames(self) -> int:
        return int(self.time_s.shape[0])

    def marker_valid(self, names: list[str] | tuple[str, ...]) -> np.ndarray:
        """Frames where all the named markers have a (measured or spline-filled) sample."""
        ok = np.ones(self.n_frames, dtype=bool)
        for name in names:
            ok &= np.all(np.isfinite(self.markers[name]), axis=1)
        return ok

    def frame_number(self, index: int) -> int:
        """The file's frame number (1-based, as Vicon shows it) of sample ``index``."""
        return self.first_frame + int(index)


# ----------------------------------------------------------------------------- detection
def detect_format(path: Path, head: bytes) -> str:
    """Format from content: C3D header key, MATLAB header, TRC 'PathFileType', Nexus sections."""
    from knee_mocap.readers.c3d import looks_like_c3d

    if head.startswith(b'MATLAB') or head[:4] == b'\x89HDF':
        return 'mat'
    if looks_like_c3d(head):
        return 'c3d'
    text = head[:4096].decode('utf-8', errors='replace').lstrip('\ufeff').lstrip()
    first = text.splitlines()[0].strip() if text else ''
    if first.startswith('PathFileType'):
        return 'trc'
    name = first.split(',')[0].strip().strip('"')
    if name in ('Trajectories', 'Model Outputs', 'Devices', 'Joints', 'Segments'):
        return 'csv'
    ext = path.suffix.lower().lstrip('.')
    if ext in FORMATS and ext != 'auto':
        return ext
    raise FormatError(path, 'format not recognised from content (expected C3D, Vicon Nexus CSV,'
                      ' TRC or MATLAB .mat)')


# ----------------------------------------------------------------------------- gaps
def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) index runs where ``mask`` is True."""
    if not mask.any():
        return []
    d = np.diff(np.concatenate(([0], mask.view(np.int8), [0])))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


def fill_gaps(name: str, xyz: np.ndarray, time_s: np.ndarray, max_gap_s: float
              ) -> tuple[np.ndarray, list[Gap]]:
    """Cubic-spline fill of interior gaps no longer than ``max_gap_s``; report all gaps.

    Gaps at the start or end of the recording cannot be interpolated and stay missing.
    """
    missing = ~np.all(np.isfinite(xyz), axis=1)
    runs = _runs(missing)
    if not runs:
        return xyz, []
    out = xyz.copy()
    out[missing] = np.nan
    n = xyz.shape[0]
    dt = float(np.median(np.diff(time_s))) if n > 1 else 0.0
    good = ~missing
    spline = None
    gaps: list[Gap] = []
    for start, stop in runs:
        duration = (stop - start) * dt
        interior = start > 0 and stop < n
        fill = interior and duration <= max_gap_s + 1e-9 and good.sum() >= 2
        if fill:
            if spline is None:
                spline = CubicSpline(time_s[good], xyz[good], axis=0)
            out[start:stop] = spline(time_s[start:stop])
        gaps.append(Gap(name, start, stop, duration, fill))
    return out, gaps


# ----------------------------------------------------------------------------- loading
def load_recording(path: str | Path, fmt: str = 'auto', aliases: Mapping[str, str] | None = None,
                   max_gap_s: float = DEFAULT_MAX_GAP_S, *,
                   marker_index: Mapping[str, int] | None = None, rate_hz: float | None = None,
                   units: str | None = None, marker_set: str | Path | MarkerSet | None = None,
                   trial: str | None = None) -> Recording:
    """Read a marker recording; see the module docstring.

    ``aliases`` (``other -> canonical`` label) extend ``config/aliases.yaml``.  For the thesis
    MATLAB layout (a frames x 3*markers ``Data`` matrix) give ``marker_index`` (label -> 1-based
    marker column group, as in the thesis code ``Data(i, 86*3-2)``), ``rate_hz`` and ``units``
    if the file does not store them.  ``marker_set``: a built-in set's name, a user set file or
    a :class:`~knee_mocap.markersets.MarkerSet` (default: recognised from the labels,
    :func:`knee_mocap.markersets.recognise`).  ``trial``: the structure to read from a ``.mat``
    file holding several (MoCap Toolbox).  Raises ``FileNotFoundError``/``OSError`` for
    unreadable files and :class:`knee_mocap.errors.RecordingError` subclasses for bad content.
    """
    path = Path(path)
    if fmt not in FORMATS:
        raise ValueError(f"format '{fmt}' not one of {', '.join(FORMATS)}")
    if not (max_gap_s >= 0 and np.isfinite(max_gap_s)):
        raise ValueError(f'max_gap_s must be a finite number >= 0, got {max_gap_s}')
    with open(path, 'rb') as fh:
        head = fh.read(8192)
    if not head:
        raise FormatError(path, 'file is empty')
    if fmt == 'auto':
        fmt = detect_format(path, head)
    raw = _read(path, fmt, marker_index=marker_index, rate_hz=rate_hz, units=units, trial=trial)
    return _finish(raw, aliases, max_gap_s, marker_set)


def _read(path: Path, fmt: str, **kw: Any) -> RawRecording:
    if fmt == 'c3d':
        from knee_mocap.readers.c3d import read_c3d
        return read_c3d(path)
    if fmt == 'csv':
        from knee_mocap.readers.nexus_csv import read_nexus_csv
        return read_nexus_csv(path)
    if fmt == 'trc':
        from knee_mocap.readers.trc import read_trc
        return read_trc(path)
    from knee_mocap.readers.mat import read_mat
    return read_mat(path, marker_index=kw.get('marker_index'), rate_hz=kw.get('rate_hz'),
                    units=kw.get('units'), trial=kw.get('trial'))


def _finish(raw: RawRecording, aliases: Mapping[str, str] | None, max_gap_s: float,
            marker_set: str | Path | MarkerSet | None = None) -> Recording:
    path = raw.path
    rate = float(raw.rate_hz)
    if not np.isfinite(rate) or rate <= 0:
        raise FormatError(path, f'frame rate {rate} is not positive', field='rate')
    n = raw.n_frames
    if n == 0:
        raise FormatError(path, 'no frames')
    for name, arr in list(raw.markers.items()) + list(raw.model_outputs.items()):
        if arr.shape != (n, 3):
            raise FormatError(path, f'has shape {arr.shape}, expected ({n}, 3)', marker=name)
    if raw.time_s is not None:
        t_abs = np.asarray(raw.time_s, dtype=float)
        bad = np.flatnonzero(~np.isfinite(t_abs))
        if bad.size:
            raise RecordingError(path, 'time is not a number', frame=_frame(raw, bad[0]),
                                 field='time')
        steps = np.diff(t_abs)
        bad = np.flatnonzero(steps <= 0)
        if bad.size:
            raise RecordingError(path, f'time not increasing ({t_abs[bad[0]]:.6g} s then '
                                 f'{t_abs[bad[0] + 1]:.6g} s)', frame=_frame(raw, bad[0] + 1),
                                 field='time')
        start_time = float(t_abs[0])
        time_s = t_abs - start_time
    else:
        start_time = (raw.first_frame - 1) / rate
        time_s = np.arange(n) / rate
    if raw.frame_numbers is not None:
        fr = np.asarray(raw.frame_numbers)
        bad = np.flatnonzero(np.diff(fr) <= 0)
        if bad.size:
            raise RecordingError(path, f'frame numbers not increasing ({fr[bad[0]]} then '
                                 f'{fr[bad[0] + 1]})', frame=int(fr[bad[0] + 1]), field='Frame')

    alias_map = load_aliases()
    found_set = recognise(raw.markers, marker_set)
    if found_set is not None:
        alias_map.update(found_set.aliases())
    alias_map.update(aliases or {})
    markers: dict[str, np.ndarray] = {}
    gaps: list[Gap] = []
    empty: list[str] = []
    valid = np.ones(n, dtype=bool)
    for name, arr in raw.markers.items():
        xyz = np.asarray(arr, dtype=float) * raw.marker_scale_to_m
        if not np.isfinite(xyz).all(axis=1).any():
            empty.append(name)
            continue
        filled, g = fill_gaps(name, xyz, time_s, max_gap_s)
        for gap in g:
            if not gap.filled:
                valid[gap.start:gap.stop] = False
        gaps.extend(g)
        markers[name] = filled
    events = []
    for ev in raw.events:
        side = ev.context.strip().lower()
        label = ev.label.strip().lower()
        kind = {'foot strike': 'heel_strike', 'heel strike': 'heel_strike', 'foot off': 'toe_off',
                'toe off': 'toe_off'}.get(label)
        if side in ('left', 'right') and kind is not None:
            events.append(GaitEvent(side, kind, float(ev.time_s - start_time), 'file'))
    events.sort(key=lambda e: e.t)
    up = raw.up_axis if raw.up_axis is not None else 2
    lab = LabelDict(markers, alias_map, path=path, empty=tuple(empty))
    up = _vertical_axis(lab, up)
    return Recording(
        path=path, fmt=raw.fmt, rate_hz=rate, time_s=time_s, markers=lab, valid=valid,
        first_frame=int(raw.first_frame), start_time_s=start_time, analogs=dict(raw.analogs),
        analog_rate_hz=raw.analog_rate_hz, subject=dict(raw.subject),
        subject_name=raw.subject_name, events=events,
        model_outputs=LabelDict(raw.model_outputs, path=path), gaps=gaps,
        empty_markers=tuple(empty), up_axis=up, max_gap_s=max_gap_s, marker_set=found_set,
        trial=raw.trial)


def _frame(raw: RawRecording, index: int) -> int:
    if raw.frame_numbers is not None and 0 <= index < len(raw.frame_numbers):
        return int(raw.frame_numbers[index])
    return int(raw.first_frame + index)


def _vertical_axis(markers: LabelDict, declared: int) -> int:
    """Lab axis pointing up: the declared one unless pelvis-above-feet markers say otherwise."""
    top = [m for m in ('LASI', 'RASI', 'LPSI', 'RPSI') if m in markers]
    bottom = [m for m in ('LANK', 'RANK', 'LHEE', 'RHEE', 'LTOE', 'RTOE') if m in markers]
    if not top or not bottom:
        return declared
    hi = np.nanmean(np.concatenate([markers[m] for m in top]), axis=0)
    lo = np.nanmean(np.concatenate([markers[m] for m in bottom]), axis=0)
    d = hi - lo
    if not np.all(np.isfinite(d)):
        return declared
    axis = int(np.argmax(np.abs(d)))
    if d[axis] < 0:
        return declared  # upside-down lab frames are not supported; keep what the file says
    return axis


def load_marker_index(path: str | Path) -> dict[str, int]:
    """Marker index map for the thesis .mat layout from YAML (``marker_index: {RKNE: 86}``)."""
    path = Path(path)
    data = read_config_yaml(path)
    table = data.get('marker_index', data) if isinstance(data, dict) else None
    if not isinstance(table, dict) or not table:
        raise ConfigError(f"{path}: field 'marker_index' must map marker names to 1-based numbers")
    for k, v in table.items():
        if not isinstance(k, str) or isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ConfigError(f"{path}: field 'marker_index.{k}' must be an integer >= 1,"
                              f' got {v!r}')
    return dict(table)
