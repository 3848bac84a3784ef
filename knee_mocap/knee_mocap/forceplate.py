"""Ground reactions from force plates: per plate, at the point rate, and per foot.

Sources
    * C3D ``FORCE_PLATFORM`` TYPE 1, 2, 3 and 4 (the C3D user guide's definitions).  After the
      reader's structural checks (:func:`knee_mocap.readers.c3d.check_size` /
      ``check_parameters``) the analog channels come from the loaded Recording when one is
      given and holds every channel (:func:`load_c3d_plates`' ``rec``; the parameters then
      from the parameter section alone, :func:`knee_mocap.readers.c3d_layout.plan_layout`, so
      the data are read once), else from one more plain ezc3d read (header, parameters, analog
      channels; ``extract_forceplat_data=False``); both give the same numbers bit for bit
      (test_forceplate_recording.py).  This module checks the ``FORCE_PLATFORM`` parameters
      itself (ezc3d throws, or computes zeros, on inconsistent ones).  What is ezc3d's and what
      is this module's:

      - ezc3d: reading the file, and the analog scaling ``(raw - OFFSET) * SCALE * GEN_SCALE``.
        It stays the reference for the TYPE 2 and 4 wrench: test_forceplate.py asserts that
        ezc3d's own ``extract_forceplat_data=True`` output (force, moment, COP and Tz) equals
        this module's to 1e-6 of each quantity's peak (measured: below 1e-14) on the Vicon walk
        and stairs trials and the four sample10 files.
      - this module, vectorised with numpy (:func:`plate_wrench_type24`): the TYPE 2 and 4
        wrench at the plate's surface centre, with ezc3d 1.7's ``ForcePlatform`` arithmetic
        (``CAL_MATRIX`` for TYPE 4, the ``ORIGIN`` transfer and its sign rule, the rotation
        from the ``CORNERS``; checked against the c3d.org sample10 spreadsheet TYPE-4.XLS and
        between its TYPE-2 and TYPE-4 files).  Not ezc3d's extraction because of its speed: its
        Python wrapper converts each analog sample's force, moment, COP and Tz one 3x1 matrix
        at a time; on bench/bench_mocap.py's 10-minute walk (3 plates, 600,000 samples each)
        ``ezc3d.c3d(path, extract_forceplat_data=True)`` took 42.8 s against 10.9 s for the
        plain read of the same file, and the numpy arithmetic 0.4 s (2-core VM, shared).  Where
        ezc3d reads a CAL_MATRIX with a first dimension other than 6 with a stride of 6, this
        module takes the ``[:6, :6, plate]`` block.
      - this module, where ezc3d 1.7 is wrong or silent: TYPE 1 (ezc3d returns the moment with
        the wrong sign, ``F x CoP - Tz``; here ``M = CoP x F + Tz``), TYPE 3 (ezc3d negates the
        whole ORIGIN when its z is positive, which mirrors the sensor offsets a, b and so the
        COP; here only az0 is made negative; a, b = 0 cannot give a COP and is reported), the
        COP and free moment from the wrench (ezc3d gives the COP also where the plate is not
        loaded), which way the force points (below), saturated / non-finite channels, zero or
        singular calibration matrices, a COP outside the plate, and the point rate.
    * Vicon Nexus CSV ``Devices`` section: the force plate devices ``<name> - Force`` (Fx Fy Fz,
      N), ``<name> - Moment`` (Mx My Mz, N.mm) and ``<name> - CoP`` (Cx Cy Cz, mm), read by
      :mod:`knee_mocap.readers.nexus_csv` into analogs named ``'<name> - Force.Fx'`` ...  The
      COP and force are taken as the file's, in the lab frame; the moment's reference point is
      not in the file, so the free moment is undefined (NaN) for this source.
    * OpenSim external loads (``*.mot``): ``ground_force_vx/vy/vz`` (N), ``ground_force_px/py/pz``
      (m), ``ground_torque_x/y/z`` (N.m, the torque at that point), with a ``1_``/``l_``/``r_``
      prefix or an ``_l_``/``_r_`` infix (Rajagopal: ``ground_force_r_vx``).  OpenSim's ground
      frame has y up; the data stay in that frame (``GroundReactions.up_axis == 1``).  A side in
      the column names assigns the load to that foot (reason 'file').

Conventions of the output (every source): lab frame of the file, metres, newtons, N.m; the force
is the ground reaction ON the subject.  A plate can only push, so under load the reaction's
vertical component is upward; where a file stores the force applied TO the plate (c3d.org
sample15, Peak Motus), force and moment are negated and ``PlateData.negated`` says so.  The COP
lies on the plate's surface (C3D: the plane through the corners' centre; other sources: the
horizontal plane through the median COP) and is NaN where the vertical force is below the load
threshold (``DEFAULT_LOAD_THRESHOLD_N``); the free moment is the torque about the COP, along the
plate normal.

Point rate: :meth:`GroundReactions.to_point_rate` with ``method`` 'decimate' (the analog sample
at each point frame's instant: every ratio-th sample from index 0), 'mean' (the ``ratio`` samples
of each frame) or 'centred' (the ``2 * (ratio // 2) + 1`` samples centred on the frame's instant,
cut at the ends: what Plug-in Gait's ``<side>GroundReactionForce`` matches to 1e-5 N on
tests/data/vicon-pig-walk), after an optional zero-phase low-pass.  The force and the moment about
a fixed point are resampled; COP and free moment are computed again from them.

Feet: :func:`assign_feet` gives each contact (a run of loaded point frames on one plate) to the
foot whose heel and toe markers (HEE, TOE), projected on the plate, are inside the plate outline
in every loaded frame.  Both feet on one plate, a foot partly off the plate, no foot over a loaded
plate, missing foot markers, or a contact with bad samples are reported as :class:`Exclusion` and
that stance is NaN in the per-foot output, never used.

Core module: no rclpy.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from knee_mocap.errors import FormatError, RecordingError
from knee_mocap.events import SIDE_PREFIX, SIDES, GaitEvent

if TYPE_CHECKING:
    from knee_mocap.recording import Recording

#: vertical force (N) above which a plate is loaded: COP defined, contact, events.
DEFAULT_LOAD_THRESHOLD_N: float = 20.0
#: ways to bring analog-rate data to the point rate (see the module docstring).
POINT_RATE_METHODS: tuple[str, ...] = ('decimate', 'mean', 'centred')
DEFAULT_POINT_RATE_METHOD: str = 'decimate'
#: Butterworth order of the optional low-pass (applied forward and backward).
DEFAULT_FILTER_ORDER: int = 4
#: a loaded run shorter than this is not a foot contact (reported, not used).
DEFAULT_MIN_CONTACT_S: float = 0.05
#: how far outside the plate outline the COP may fall before the sample is refused (m).
DEFAULT_COP_MARGIN_M: float = 0.05
#: how far outside the plate outline a foot marker may be and still count as on the plate (m).
DEFAULT_OUTLINE_MARGIN_M: float = 0.0
#: consecutive analog samples at a channel's extreme that count as saturation (float data).
SATURATION_RUN: int = 5
#: a foot marker faster than this (m/s) is in the air, not on a plate.
DEFAULT_MAX_FOOT_SPEED_M_S: float = 1.5
#: a foot marker higher than this above a plate (m) is not standing on it.
DEFAULT_MAX_FOOT_HEIGHT_M: float = 0.12
#: plates without outline: the COP must be this close (m) to a foot's heel-toe segment.
DEFAULT_COP_FOOT_DISTANCE_M: float = 0.1
#: foot markers used for the assignment, per side: heel and toe.
FOOT_MARKERS: tuple[str, ...] = ('HEE', 'TOE')
#: where an assignment or event comes from.
SOURCES = ('c3d', 'nexus_csv', 'opensim_mot')


@dataclass(frozen=True)
class Exclusion:
    """A plate's load left out: plate number (1-based), point frames ``start``..``stop-1``.

    ``frame`` is the file's frame number of the first offending frame (Vicon numbering),
    ``side`` the foot concerned where known.
    """

    plate: int
    start: int
    stop: int
    reason: str
    side: str | None = None
    frame: int | None = None

    def message(self) -> str:
        """One line for the command line."""
        who = f' ({self.side} foot)' if self.side else ''
        at = f', from file frame {self.frame}' if self.frame is not None else ''
        return (f'force plate {self.plate}{who}: {self.reason} (frames {self.start}..'
                f'{self.stop - 1}{at}); left out')


@dataclass(frozen=True)
class PlateGeometry:
    """A plate's outline and frame in the lab (m): ``corners_m`` (4, 3), C3D corner order."""

    corners_m: np.ndarray
    #: plate axes as columns (lab <- plate), from the corners as in the C3D user guide.
    rotation: np.ndarray

    @classmethod
    def from_corners(cls, corners_m: np.ndarray) -> PlateGeometry:
        c = np.asarray(corners_m, dtype=float).reshape(4, 3)
        ax = c[0] - c[1]
        ay = c[0] - c[3]
        az = np.cross(ax, ay)
        ay = np.cross(az, ax)
        norms = [np.linalg.norm(v) for v in (ax, ay, az)]
        if not all(np.isfinite(n) and n > 1e-9 for n in norms):
            raise ValueError('degenerate plate corners')
        rot = np.stack([ax / norms[0], ay / norms[1], az / norms[2]], axis=1)
        return cls(corners_m=c, rotation=rot)

    @property
    def centre_m(self) -> np.ndarray:
        return np.asarray(self.corners_m.mean(axis=0))

    def inside(self, points_m: np.ndarray, margin_m: float = 0.0) -> np.ndarray:
        """(n,) True where the point, projected on the plate plane, is inside the outline.

        The outline is the corners' quadrilateral grown by ``margin_m``; NaN points are False.
        """
        p = np.atleast_2d(np.asarray(points_m, dtype=float))
        local = (p - self.centre_m) @ self.rotation  # plate coordinates
        corners = (self.corners_m - self.centre_m) @ self.rotation
        hx = 0.5 * (np.max(corners[:, 0]) - np.min(corners[:, 0])) + margin_m
        hy = 0.5 * (np.max(corners[:, 1]) - np.min(corners[:, 1])) + margin_m
        with np.errstate(invalid='ignore'):
            ok = (np.abs(local[:, 0]) <= hx) & (np.abs(local[:, 1]) <= hy)
        return ok & np.all(np.isfinite(p), axis=1)


@dataclass
class PlateData:
    """One plate's ground reaction at ``rate_hz``, lab frame, SI, on the subject.

    ``force_n`` and ``moment_nm`` (moment about ``ref_m``) are the primary data; ``cop_m`` and
    ``free_moment_nm`` are computed from them (NaN where not loaded or not valid).  ``valid`` is
    False at samples refused (saturated, non-finite, COP off the plate ...), see ``issues``.
    """

    number: int
    rate_hz: float
    force_n: np.ndarray
    moment_nm: np.ndarray
    ref_m: np.ndarray
    normal: np.ndarray  # unit, upward
    valid: np.ndarray
    cop_m: np.ndarray
    free_moment_nm: np.ndarray
    loaded: np.ndarray
    geometry: PlateGeometry | None = None
    plate_type: int | None = None
    has_free_moment: bool = True
    has_cop: bool = True
    negated: bool = False
    side: str | None = None  # set when the file says which foot (OpenSim l_/r_ columns)
    label: str = ''

    @property
    def n_samples(self) -> int:
        return int(self.force_n.shape[0])

    @property
    def vertical_n(self) -> np.ndarray:
        """(n,) force component along the plate's upward normal."""
        with np.errstate(invalid='ignore', over='ignore'):
            return np.asarray(self.force_n @ self.normal)


@dataclass
class GroundReactions:
    """Every plate of a recording: ``plates`` at ``rate_hz`` (the analog rate, or the point rate
    after :meth:`to_point_rate`).  ``message`` is set (and ``plates`` empty) when the file has no
    force plates; ``issues`` lists samples refused at plate level."""

    path: Path
    source: str
    rate_hz: float
    point_rate_hz: float | None
    plates: list[PlateData]
    up_axis: int = 2
    first_frame: int = 1
    threshold_n: float = DEFAULT_LOAD_THRESHOLD_N
    issues: list[Exclusion] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    message: str | None = None
    method: str | None = None  # set by to_point_rate
    cutoff_hz: float | None = None
    #: time of the first sample on the file's clock (s): C3D (first frame - 1) / point rate,
    #: Nexus CSV the same from its Frame column, OpenSim the first ``time``
    start_time_s: float = 0.0

    @property
    def empty(self) -> bool:
        return not self.plates

    @property
    def ratio(self) -> int:
        """Analog samples per point frame (an integer; refused otherwise when loading)."""
        if self.point_rate_hz is None:
            return 1
        return int(round(self.rate_hz / self.point_rate_hz))

    def to_point_rate(self, method: str = DEFAULT_POINT_RATE_METHOD,
                      cutoff_hz: float | None = None, order: int = DEFAULT_FILTER_ORDER,
                      n_frames: int | None = None) -> GroundReactions:
        """The same plates at the point rate; see the module docstring for ``method``.

        ``cutoff_hz``: zero-phase Butterworth low-pass of force and moment before resampling
        (None: no filter).  ``n_frames``: number of point frames (default: what the analog
        samples cover).  A point frame is valid where every analog sample used is valid.
        """
        if method not in POINT_RATE_METHODS:
            raise ValueError(f"point-rate method '{method}' not one of"
                             f" {', '.join(POINT_RATE_METHODS)}")
        if self.point_rate_hz is None or self.method is not None:
            raise ValueError('to_point_rate needs analog-rate data with a point rate')
        r = self.ratio
        plates = []
        for p in self.plates:
            force, moment = p.force_n, p.moment_nm
            if cutoff_hz is not None:
                from knee_mocap.filters import lowpass

                force = lowpass(np.where(p.valid[:, None], force, np.nan), self.rate_hz,
                                cutoff_hz, order)
                moment = lowpass(np.where(p.valid[:, None], moment, np.nan), self.rate_hz,
                                 cutoff_hz, order)
            n = n_frames if n_frames is not None else -(-p.n_samples // r)
            f = resample_to_frames(force, r, n, method)
            m = resample_to_frames(moment, r, n, method)
            ok = resample_to_frames(np.where(p.valid, 0.0, np.nan)[:, None], r, n, method)[:, 0]
            valid = np.isfinite(ok) & np.all(np.isfinite(f), axis=1) & np.all(np.isfinite(m),
                                                                                axis=1)
            plates.append(_finish_plate(replace(p, rate_hz=self.point_rate_hz, force_n=f,
                                                moment_nm=m, valid=valid), self.threshold_n))
        return replace(self, rate_hz=float(self.point_rate_hz), plates=plates, method=method,
                       cutoff_hz=cutoff_hz)


def resample_to_frames(x: np.ndarray, ratio: int, n_frames: int, method: str) -> np.ndarray:
    """(n_analog, k) -> (n_frames, k): frame ``i`` is at analog sample ``i * ratio``.

    'decimate': that sample; 'mean': samples ``i*ratio .. i*ratio + ratio - 1``; 'centred':
    samples ``i*ratio - ratio//2 .. i*ratio + ratio//2`` (cut at the ends).  Frames beyond the
    analog data are NaN; a NaN sample makes the frame NaN.
    """
    x = np.asarray(x, dtype=float)
    out = np.full((n_frames,) + x.shape[1:], np.nan)
    n_a = x.shape[0]
    if method == 'decimate':
        idx = np.arange(n_frames) * ratio
        ok = idx < n_a
        out[ok] = x[idx[ok]]
        return out
    if method == 'mean':
        lo = np.arange(n_frames) * ratio
        hi = lo + ratio
    elif method == 'centred':
        half = ratio // 2
        lo = np.maximum(np.arange(n_frames) * ratio - half, 0)
        hi = np.arange(n_frames) * ratio + half + 1
    else:
        raise ValueError(f"point-rate method '{method}' not one of {', '.join(POINT_RATE_METHODS)}")
    hi = np.minimum(hi, n_a)
    csum = np.concatenate([np.zeros((1,) + x.shape[1:]), np.cumsum(x, axis=0)])
    ok = lo < hi
    if method == 'mean':
        ok &= (np.arange(n_frames) * ratio + ratio) <= n_a  # a frame's samples all present
    cnt = (hi - lo)[ok].reshape((-1,) + (1,) * (x.ndim - 1))
    out[ok] = (csum[hi[ok]] - csum[lo[ok]]) / cnt
    return out


# ----------------------------------------------------------------------------- wrench algebra
def cop_and_free_moment(force_n: np.ndarray, moment_nm: np.ndarray, ref_m: np.ndarray,
                        normal: np.ndarray, threshold_n: float = DEFAULT_LOAD_THRESHOLD_N
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """COP on the plane through ``ref_m`` with unit ``normal``, and the free moment.

    ``moment_nm`` is the moment about ``ref_m``.  With r = COP - ref in the plane,
    M = r x F + T n, so r = n x M / (n . F) and T n = ((M - r x F) . n) n.  Returns
    ``(cop (n,3), free_moment (n,3), loaded (n,))``; NaN where ``F . n <= threshold_n``.
    """
    with np.errstate(invalid='ignore', over='ignore', divide='ignore'):
        fn = force_n @ normal
        loaded = fn > threshold_n
        # computed on the loaded rows only (most analog samples of a walk are unloaded)
        at = np.flatnonzero(loaded)
        f, m = force_n[at], moment_nm[at]
        r = np.cross(normal, m) / fn[at, None]
        t = np.sum((m - np.cross(r, f)) * normal, axis=1)
        cop = np.full(np.shape(force_n), np.nan)
        free = np.full(np.shape(force_n), np.nan)
        cop[at] = (ref_m[at] if np.ndim(ref_m) == 2 else ref_m) + r
        free[at] = t[:, None] * normal
    return cop, free, loaded


def _finish_plate(p: PlateData, threshold_n: float) -> PlateData:
    f = np.where(p.valid[:, None], p.force_n, np.nan)
    m = np.where(p.valid[:, None], p.moment_nm, np.nan)
    cop, free, loaded = cop_and_free_moment(f, m, p.ref_m, p.normal, threshold_n)
    if not p.has_cop:
        cop = np.full_like(cop, np.nan)
    if not p.has_free_moment:
        free = np.full_like(free, np.nan)
    return replace(p, force_n=f, moment_nm=m, cop_m=cop, free_moment_nm=free,
                   loaded=loaded & p.valid)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    if not mask.any():
        return []
    d = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


def _normalise_direction(p: PlateData, threshold_n: float, notes: list[str]) -> PlateData:
    """Negate a plate whose loaded vertical force points down (the force on the plate)."""
    with np.errstate(invalid='ignore', over='ignore'):
        fn = p.force_n @ p.normal
        big = np.abs(fn) > threshold_n
    if big.any() and np.nanmedian(fn[big]) < 0:
        notes.append(f'force plate {p.number}: the file gives the force applied to the plate;'
                     ' negated to the reaction on the subject')
        return replace(p, force_n=-p.force_n, moment_nm=-p.moment_nm, negated=True)
    return p


# ----------------------------------------------------------------------------- C3D
def _param(params: dict, group: str, name: str) -> np.ndarray | None:
    try:
        return np.asarray(params[group][name]['value'])
    except (KeyError, TypeError):
        return None


def _c3d_plate_params(path: Path, params: dict, n_analog: int) -> list[dict[str, Any]]:
    """Per plate: type, channel indices (0-based), corners (4,3), origin (3,), cal (6,6)|None.

    Every inconsistency ezc3d would throw on (or compute garbage from) is a FormatError naming
    the FORCE_PLATFORM field.
    """
    used = _param(params, 'FORCE_PLATFORM', 'USED')
    n = int(np.ravel(used)[0]) if used is not None and used.size else 0
    if n <= 0:
        return []
    if n > 64:
        raise FormatError(path, f'{n} force plates is not plausible', field='FORCE_PLATFORM:USED')

    def need(name: str) -> np.ndarray:
        val = _param(params, 'FORCE_PLATFORM', name)
        if val is None or val.size == 0:
            raise FormatError(path, f'missing, needed for {n} force plate(s)',
                              field=f'FORCE_PLATFORM:{name}')
        if not np.issubdtype(val.dtype, np.number):
            raise FormatError(path, 'is not numeric', field=f'FORCE_PLATFORM:{name}')
        return val

    types = np.ravel(need('TYPE'))
    if types.size < n:
        raise FormatError(path, f'{types.size} values for {n} plates', field='FORCE_PLATFORM:TYPE')
    channel = need('CHANNEL')
    corners = np.asarray(need('CORNERS'), dtype=float)
    origin = np.asarray(need('ORIGIN'), dtype=float)
    cal = _param(params, 'FORCE_PLATFORM', 'CAL_MATRIX')
    out = []
    for i in range(n):
        typ = int(types[i])
        if typ not in (1, 2, 3, 4):
            raise FormatError(path, f'plate {i + 1}: type {typ} is not supported (TYPE 1-4)',
                              field='FORCE_PLATFORM:TYPE')
        n_ch = 8 if typ == 3 else 6
        ch = channel.reshape(channel.shape[0], -1) if channel.ndim >= 2 else channel[:, None]
        if ch.shape[0] < n_ch or ch.shape[1] <= i:
            raise FormatError(path, f'plate {i + 1}: dimensions {list(channel.shape)} give no'
                              f' {n_ch} channels for it', field='FORCE_PLATFORM:CHANNEL')
        idx = [int(v) for v in ch[:n_ch, i]]
        if any(not 1 <= v <= n_analog for v in idx):
            raise FormatError(path, f'plate {i + 1}: channel numbers {idx} outside 1..{n_analog}',
                              field='FORCE_PLATFORM:CHANNEL')
        if corners.size < 12 * (i + 1) or origin.size < 3 * (i + 1):
            raise FormatError(path, f'plate {i + 1}: too few CORNERS/ORIGIN values',
                              field='FORCE_PLATFORM:CORNERS')
        # ezc3d's array is (3, 4, n) for CORNERS and (3, n) for ORIGIN (C3D column order)
        # otherwise the values in the file's order, as ezc3d reads them
        c = corners.reshape(3, 4, -1)[:, :, i].T if corners.ndim == 3 else \
            corners.ravel(order='F')[12 * i:12 * i + 12].reshape(4, 3)
        o = origin.reshape(3, -1)[:, i] if origin.ndim == 2 else \
            origin.ravel(order='F')[3 * i:3 * i + 3]
        if not (np.all(np.isfinite(c)) and np.all(np.isfinite(o))):
            raise FormatError(path, f'plate {i + 1}: CORNERS/ORIGIN not finite',
                              field='FORCE_PLATFORM:CORNERS')
        try:
            PlateGeometry.from_corners(c)
        except ValueError:
            raise FormatError(path, f'plate {i + 1}: the corners do not span a plate',
                              field='FORCE_PLATFORM:CORNERS') from None
        m: np.ndarray | None = None
        if typ == 4:  # (6, 6, plates) as the C3D user guide and ezc3d want it
            if cal is None or cal.ndim != 3 or cal.shape[2] <= i or cal.shape[0] < 6 or \
                    cal.shape[1] < 6:
                raise FormatError(path, f'plate {i + 1} (TYPE 4): no 6x6 calibration matrix',
                                  field='FORCE_PLATFORM:CAL_MATRIX')
            m = np.asarray(cal, dtype=float).reshape(cal.shape[0], cal.shape[1], -1)[:6, :6, i]
        out.append(dict(type=typ, channels=[v - 1 for v in idx], corners=c, origin=o, cal=m))
    return out


def _analog_meta(params: dict, n_analog: int) -> dict[str, np.ndarray]:
    def arr(name: str, default: float) -> np.ndarray:
        v = _param(params, 'ANALOG', name)
        out = np.full(n_analog, default, dtype=float)
        if v is not None and v.size and np.issubdtype(v.dtype, np.number):
            flat = np.ravel(v).astype(float)[:n_analog]
            out[:flat.size] = flat
        return out

    gen = _param(params, 'ANALOG', 'GEN_SCALE')
    gen_scale = float(np.ravel(gen)[0]) if gen is not None and gen.size else 1.0
    bits = _param(params, 'ANALOG', 'BITS')
    fmt = _param(params, 'ANALOG', 'FORMAT')
    return dict(scale=arr('SCALE', 1.0), offset=arr('OFFSET', 0.0), gen_scale=np.array(gen_scale),
                bits=np.array(int(np.ravel(bits)[0]) if bits is not None and bits.size and
                              np.issubdtype(bits.dtype, np.number) else 12),
                unsigned=np.array(bool(fmt is not None and fmt.size and
                                       str(np.ravel(fmt)[0]).strip().upper() == 'UNSIGNED')))


def _saturated(analog: Sequence[np.ndarray], meta: dict[str, np.ndarray], ch: int,
               integer: bool) -> np.ndarray:
    """(n,) True at samples of channel ``ch`` that are clipped.

    Integer files: the raw count ``value / (SCALE * GEN_SCALE) + OFFSET`` at the ADC's limit
    (``ANALOG:BITS``, signed unless FORMAT is UNSIGNED, with the offset binary of unsigned
    12-bit AMTI data).  Any file: ``SATURATION_RUN`` or more consecutive equal non-zero samples
    at the channel's maximum or minimum (a channel flat at its extreme).
    """
    v = analog[ch]
    out = np.zeros(v.shape, dtype=bool)
    if integer:
        s = float(meta['scale'][ch]) * float(meta['gen_scale'])
        if s != 0 and np.isfinite(s):
            raw = np.rint(v / s + float(meta['offset'][ch]))
            bits = int(meta['bits'])
            bits = bits if 1 <= bits <= 16 else 16
            if bool(meta['unsigned']) or float(meta['offset'][ch]) > 0:
                lo, hi = 0.0, 2.0 ** bits - 1
            else:
                lo, hi = -(2.0 ** (bits - 1)), 2.0 ** (bits - 1) - 1
            with np.errstate(invalid='ignore'):
                out |= (raw <= lo) | (raw >= hi)
    finite = np.isfinite(v)
    if finite.any() and np.nanmax(v) != np.nanmin(v):  # a constant channel is not clipped
        base = float(np.nanmedian(v))
        span = float(np.nanmax(v) - np.nanmin(v))
        for extreme in (np.nanmax(v), np.nanmin(v)):
            if extreme == 0 or abs(extreme - base) < 0.5 * span:
                continue  # the unloaded level (c3d.org sample09 ends on 20 samples of it)
            for a, b in _runs(v == extreme):
                if b - a >= SATURATION_RUN:
                    out[a:b] = True
    return out


def _c3d_units(path: Path, params: dict, channels: list[int], typ: int) -> tuple[float, float]:
    """(length scale to m, moment scale to N.m) for one plate: POINT:UNITS, as ezc3d uses it.

    The moment channels' ANALOG:UNITS (TYPE 2/4) must agree with N.<POINT:UNITS> when they name
    a unit (ezc3d adds F x ORIGIN in POINT:UNITS to the moment channels).
    """
    from knee_mocap.readers.base import length_scale

    units = _param(params, 'POINT', 'UNITS')
    u = str(np.ravel(units)[0]).strip() if units is not None and units.size else 'mm'
    scale = length_scale(u or 'mm', path, 'POINT:UNITS')
    a_units = _param(params, 'ANALOG', 'UNITS')
    if typ in (2, 4) and a_units is not None and a_units.size > max(channels):
        for ch in channels[3:6]:
            txt = str(np.ravel(a_units)[ch]).strip().lower().replace('.', '').replace('*', '')
            known = {'nmm': 1e-3, 'nm': 1.0}
            if txt in known and abs(known[txt] - scale) > 1e-12:
                raise FormatError(path, f"moment channel {ch + 1} is in '{txt}' but the points"
                                  f" are in '{u}' (ezc3d would add the two)",
                                  field='ANALOG:UNITS')
    return scale, scale


def plate_wrench_type24(channels: np.ndarray, origin: np.ndarray, rotation: np.ndarray,
                        cal: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Force and moment (n, 3) in the lab frame, about the plate's surface centre, of a C3D
    TYPE 2 (``cal`` None) or TYPE 4 plate, as ezc3d 1.7's ``ForcePlatform`` computes them.

    ``channels`` (6, n): Fx Fy Fz Mx My Mz, scaled analog values (``(raw - OFFSET) * SCALE *
    GEN_SCALE``, ezc3d's ``data['analogs']``); TYPE 4 multiplies them by the 6x6 ``cal``
    (row = output).  ``origin`` (3,): ``FORCE_PLATFORM:ORIGIN`` in POINT units, the sensor
    origin seen from the surface centre in plate axes, negated as a whole when its z is positive
    (ezc3d's rule; AMTI writes the opposite vector).  ``rotation``: plate axes as columns
    (:class:`PlateGeometry`).  The moment is in the channels' unit (N.<POINT:UNITS>).
    """
    o = np.asarray(origin, dtype=float)
    if o[2] > 0:
        o = -o
    # non-finite samples stay non-finite (the loader refuses them), without warnings
    with np.errstate(invalid='ignore', over='ignore'):
        raw = np.asarray(channels, dtype=float)
        if cal is not None:
            raw = np.asarray(cal, dtype=float) @ raw
        f_loc = np.ascontiguousarray(raw[:3].T)
        m_loc = raw[3:].T + np.cross(f_loc, o)  # the moment carried from the sensor to the centre
        return f_loc @ rotation.T, m_loc @ rotation.T


def _recorded_analogs(path: Path, rec: Recording | None
                      ) -> tuple[Any, Any, list[np.ndarray]] | None:
    """``(parameters, header, analog channels)`` of C3D ``path`` without reading its data again:
    the parameter section (:func:`knee_mocap.readers.c3d_layout.plan_layout`, ezc3d's layout)
    and the scaled analog channels the loaded Recording ``rec`` holds, in channel order.

    None (read the file again) unless ``rec`` holds every channel (labels unique) for the frames
    and at the rate the header gives, so that the result is what a fresh read gives.
    """
    if rec is None or rec.fmt != 'c3d' or not rec.analogs or rec.analog_rate_hz is None:
        return None
    from knee_mocap.readers.c3d_layout import plan_layout

    try:
        plan = plan_layout(path)
    except (RecordingError, ValueError, IndexError, OverflowError):
        return None
    header = plan.header()
    channels = list(rec.analogs.values())
    n_samples = plan.n_frames * plan.per_frame
    if (plan.n_channels != len(channels) or plan.n_frames != rec.n_frames
            or plan.first_frame != rec.first_frame or float(plan.rate) != float(rec.rate_hz)
            or float(header['analogs']['frame_rate']) != float(rec.analog_rate_hz)
            or any(np.shape(c) != (n_samples,) for c in channels)):
        return None
    return plan.params, header, channels


def load_c3d_plates(path: Path, threshold_n: float = DEFAULT_LOAD_THRESHOLD_N,
                    cop_margin_m: float = DEFAULT_COP_MARGIN_M,
                    rec: Recording | None = None) -> GroundReactions:
    """Force plates of a C3D file (see the module docstring).

    ``rec``: the file already loaded (:func:`knee_mocap.recording.load_recording`); its analog
    channels are used with the file's parameter section instead of reading the data again with
    ezc3d (the same numbers: test_forceplate compares both paths on every sample file with
    plates).  Without it, or where it does not hold every channel, the file is read with ezc3d.
    """
    from knee_mocap.readers.c3d import check_parameters, check_size

    check_size(path)
    check_parameters(path)
    recorded = _recorded_analogs(path, rec)
    channels: Sequence[np.ndarray]
    if recorded is not None:
        params, header, channels = recorded
    else:
        import ezc3d

        try:  # one read: the wrenches are computed below, not by ezc3d (module docstring)
            content = ezc3d.c3d(str(path), extract_forceplat_data=False)
        except Exception as exc:
            raise FormatError(path, f'not a readable C3D file ({type(exc).__name__}: {exc})'
                              ) from None
        params, header = content['parameters'], content['header']
        channels = np.asarray(content['data']['analogs'], dtype=float)[0]
        del content
    point_rate = float(header['points']['frame_rate'])
    first_frame = int(header['points']['first_frame']) + 1
    n_analog = int(header['analogs']['size'])
    plates_p = _c3d_plate_params(path, params, n_analog) if 'FORCE_PLATFORM' in params else []
    if not plates_p:
        return GroundReactions(path=path, source='c3d', rate_hz=point_rate,
                               point_rate_hz=point_rate, plates=[], first_frame=first_frame,
                               threshold_n=threshold_n, message=f'no force plates in {path}')
    analog_rate = float(header['analogs']['frame_rate'])
    if not (np.isfinite(point_rate) and point_rate > 0 and np.isfinite(analog_rate)
            and analog_rate > 0):
        raise FormatError(path, f'point rate {point_rate} / analog rate {analog_rate} Hz not'
                          ' positive', field='ANALOG:RATE')
    for grp in ('ANALOG', 'POINT'):  # the parameters must say what the header does
        val = _param(params, grp, 'RATE')
        stated = float(np.ravel(val)[0]) if val is not None and val.size and \
            np.issubdtype(val.dtype, np.number) else None
        want = analog_rate if grp == 'ANALOG' else point_rate
        if stated is not None and not abs(stated - want) <= 1e-3 * want:
            ratio = stated / point_rate if grp == 'ANALOG' else (
                analog_rate / stated if stated else float('inf'))
            whole = bool(np.isfinite(ratio)) and abs(ratio - round(ratio)) <= 1e-6 * abs(ratio)
            what = 'not what the header says' if whole else \
                'not an integer multiple of the point rate'
            raise FormatError(path, f'{grp}:RATE {stated:g} Hz is {what} ({analog_rate:g} Hz'
                              f' analog, {point_rate:g} Hz points in the header)',
                              field=f'{grp}:RATE')
    ratio = analog_rate / point_rate
    if abs(ratio - round(ratio)) > 1e-6 * ratio or round(ratio) < 1:
        raise FormatError(path, f'analog rate {analog_rate:g} Hz is not an integer multiple of'
                          f' the point rate {point_rate:g} Hz', field='ANALOG:RATE')
    meta = _analog_meta(params, len(channels))
    scale_word = 0.0
    try:
        import struct
        with open(path, 'rb') as fh:
            hb = fh.read(512)
            fh.seek((hb[0] - 1) * 512)
            proc = fh.read(4)[3] - 83
        if proc == 2:
            scale_word = -1.0 if hb[13] & 0x80 else 1.0
        else:
            scale_word = struct.unpack(('>' if proc == 3 else '<') + 'f', hb[12:16])[0]
    except (OSError, IndexError, struct.error):
        pass
    integer = scale_word > 0
    gr = GroundReactions(path=path, source='c3d', rate_hz=analog_rate, point_rate_hz=point_rate,
                         plates=[], first_frame=first_frame, threshold_n=threshold_n,
                         start_time_s=(first_frame - 1) / point_rate)
    for i, pp in enumerate(plates_p):
        number = i + 1
        length, mscale = _c3d_units(path, params, pp['channels'], pp['type'])
        geom = PlateGeometry.from_corners(pp['corners'] * length)
        ch = np.stack([np.asarray(channels[j], dtype=float) for j in pp['channels']])
        n = ch.shape[1]
        valid = np.all(np.isfinite(ch), axis=0)
        for k in range(len(pp['channels'])):
            sat = _saturated(channels, meta, pp['channels'][k], integer)
            if sat.any():
                first = int(np.flatnonzero(sat)[0])
                gr.issues.append(Exclusion(number, first // int(round(ratio)),
                                           int(np.flatnonzero(sat)[-1]) // int(round(ratio)) + 1,
                                           f'analog channel {pp["channels"][k] + 1} saturated',
                                           frame=first_frame + first // int(round(ratio))))
                valid &= ~sat
        if not np.all(np.isfinite(ch)):
            bad = np.flatnonzero(~np.all(np.isfinite(ch), axis=0))
            gr.issues.append(Exclusion(number, int(bad[0]) // int(round(ratio)),
                                       int(bad[-1]) // int(round(ratio)) + 1,
                                       'analog samples not finite (NaN/inf)',
                                       frame=first_frame + int(bad[0]) // int(round(ratio))))
        has_cop = True
        centre = geom.centre_m
        rot = geom.rotation
        if pp['type'] == 4 and pp['cal'] is not None:
            cal = pp['cal']
            s = np.linalg.svd(cal, compute_uv=False)
            if not np.all(np.isfinite(s)) or s[0] == 0 or s[-1] / s[0] < 1e-9:
                gr.issues.append(Exclusion(number, 0, n // int(round(ratio)),
                                           'calibration matrix is zero or singular'))
                valid[:] = False
        if pp['type'] in (2, 4):
            force, moment = plate_wrench_type24(ch, pp['origin'], rot, pp['cal'])
            moment = moment * mscale
        elif pp['type'] == 3:
            a, b, az0 = (float(v) * length for v in pp['origin'])
            az0 = -abs(az0)
            fx12, fx34, fy14, fy23, fz1, fz2, fz3, fz4 = ch
            f_loc = np.stack([fx12 + fx34, fy14 + fy23, fz1 + fz2 + fz3 + fz4], axis=1)
            m_loc = np.stack([b * (fz1 + fz2 - fz3 - fz4), a * (-fz1 + fz2 + fz3 - fz4),
                              b * (-fx12 + fx34) + a * (fy14 - fy23)], axis=1)
            m_loc = m_loc + np.cross(f_loc, np.array([0.0, 0.0, az0]))
            force, moment = f_loc @ rot.T, m_loc @ rot.T
            if a == 0 or b == 0:
                has_cop = False
                gr.notes.append(f'force plate {number} (TYPE 3): ORIGIN gives no sensor offsets'
                                ' (a, b = 0): no COP or moments, force only')
        else:  # TYPE 1: Fx Fy Fz Px Py Tz in plate coordinates about the surface centre
            f_loc = ch[:3].T
            r_loc = np.stack([ch[3], ch[4], np.zeros(n)], axis=1) * length
            t_loc = np.stack([np.zeros(n), np.zeros(n), ch[5] * mscale], axis=1)
            force = f_loc @ rot.T
            moment = (np.cross(r_loc, f_loc) + t_loc) @ rot.T
        normal = rot[:, 2].copy()
        up_axis = int(np.argmax(np.abs(normal)))
        if normal[up_axis] < 0:
            normal = -normal
        valid &= np.all(np.isfinite(force), axis=1) & np.all(np.isfinite(moment), axis=1)
        plate = PlateData(number=number, rate_hz=analog_rate, force_n=force, moment_nm=moment,
                          ref_m=centre, normal=normal, valid=valid, cop_m=force, free_moment_nm=force,
                          loaded=valid, geometry=geom, plate_type=pp['type'], has_cop=has_cop,
                          label=f'plate {number}')
        plate = _normalise_direction(plate, threshold_n, gr.notes)
        plate = _finish_plate(plate, threshold_n)
        if has_cop:
            plate = _check_cop(plate, gr, cop_margin_m, int(round(ratio)), threshold_n)
        gr.plates.append(plate)
        gr.up_axis = up_axis
    return gr


def _check_cop(p: PlateData, gr: GroundReactions, margin_m: float, ratio: int,
               threshold_n: float) -> PlateData:
    """Refuse loaded samples whose COP falls outside the outline grown by ``margin_m``."""
    assert p.geometry is not None
    off = p.loaded.copy()
    off[off] = ~p.geometry.inside(p.cop_m[off], margin_m)
    if not off.any():
        return p
    # just above the threshold the COP is noise (c3d.org sample01: 21 N, 10 cm off): not loaded
    light = off & (p.vertical_n < 2.0 * threshold_n)
    if light.any():
        gr.notes.append(f'force plate {p.number}: {int(light.sum())} samples with a vertical force'
                        f' under {2 * threshold_n:g} N and the COP off the plate taken as unloaded')
        p = replace(p, loaded=p.loaded & ~light, cop_m=np.where(light[:, None], np.nan, p.cop_m),
                    free_moment_nm=np.where(light[:, None], np.nan, p.free_moment_nm))
        off &= ~light
        if not off.any():
            return p
    idx = np.flatnonzero(off)
    gr.issues.append(Exclusion(p.number, int(idx[0]) // ratio, int(idx[-1]) // ratio + 1,
                               f'COP outside the plate outline (+{margin_m:g} m) at'
                               f' {idx.size} loaded samples',
                               frame=gr.first_frame + int(idx[0]) // ratio))
    return _finish_plate(replace(p, valid=p.valid & ~off), threshold_n)


# ----------------------------------------------------------------------------- loader
def load_ground_reactions(source: str | Path | Recording,
                          threshold_n: float = DEFAULT_LOAD_THRESHOLD_N,
                          cop_margin_m: float = DEFAULT_COP_MARGIN_M) -> GroundReactions:
    """Plates of a recording at the analog rate; see the module docstring.

    ``source``: a path (C3D, Nexus CSV, OpenSim ``.mot``) or a loaded :class:`Recording` (its
    file is read again for C3D; a Nexus CSV recording's analogs are used as they are).  A file
    without force plates gives ``GroundReactions`` with no plates and ``message`` set; bad
    content raises :class:`knee_mocap.errors.RecordingError` subclasses (one line).
    """
    if not (np.isfinite(threshold_n) and threshold_n >= 0):
        raise ValueError(f'threshold_n must be a finite number >= 0, got {threshold_n}')
    rec = None
    if isinstance(source, (str, Path)):
        path = Path(source)
    else:
        rec = source
        path = rec.path
    with open(path, 'rb') as fh:
        head = fh.read(8192)
    if not head:
        raise FormatError(path, 'file is empty')
    text = head.decode('utf-8', errors='replace').lstrip('\ufeff').lstrip()
    from knee_mocap.readers.c3d import looks_like_c3d

    if looks_like_c3d(head):
        return load_c3d_plates(path, threshold_n, cop_margin_m, rec)
    if 'endheader' in text and ('ground_force' in text or 'ground_torque' in text or
                                path.suffix.lower() in ('.mot', '.sto')):
        return load_mot_plates(path, threshold_n)
    first = text.splitlines()[0].split(',')[0].strip().strip('"') if text else ''
    if first in ('Trajectories', 'Model Outputs', 'Devices', 'Joints', 'Segments'):
        if rec is None:
            from knee_mocap.recording import load_recording
            rec = load_recording(path)
        return nexus_plates(rec, threshold_n)
    return GroundReactions(path=path, source='none', rate_hz=0.0, point_rate_hz=None, plates=[],
                           threshold_n=threshold_n, message=f'no force plates in {path}')


#: the fields that give a force source's rate and start, for the messages of check_time_base
_TIME_FIELDS: dict[str, tuple[str, str]] = {
    'c3d': ('ANALOG:RATE', 'first frame'), 'nexus_csv': ('Devices rate', 'Frame'),
    'opensim_mot': ('time', 'time')}


def check_time_base(rec: Recording, grf: GroundReactions) -> None:
    """Forces from another file than the markers: the two must share one clock and one lab.

    The force rate must be an integer multiple of the marker rate, the first force sample must
    be at the first marker frame's time (within half a force sample; both on the files' own
    clocks, :attr:`Recording.start_time_s` and :attr:`GroundReactions.start_time_s`) and both
    must have the same vertical axis; otherwise a :class:`FormatError` naming the force file and
    its field (one line).  A force file shorter than the markers is not refused: the frames it
    does not cover are reported as without valid force data.
    """
    if grf.empty:
        return
    rate_field, start_field = _TIME_FIELDS.get(grf.source, ('rate', 'start'))
    ratio = grf.rate_hz / rec.rate_hz
    if not (np.isfinite(ratio) and round(ratio) >= 1 and
            abs(ratio - round(ratio)) <= 1e-6 * ratio):
        raise FormatError(grf.path, f'force rate {grf.rate_hz:.6g} Hz is not an integer multiple'
                          f' of the {rec.rate_hz:g} Hz marker rate of {rec.path.name}',
                          field=rate_field)
    if grf.point_rate_hz is not None and abs(grf.point_rate_hz - rec.rate_hz) > 1e-6 * rec.rate_hz:
        raise FormatError(grf.path, f'frame rate {grf.point_rate_hz:g} Hz differs from the'
                          f' {rec.rate_hz:g} Hz of {rec.path.name}', field=rate_field)
    lag = grf.start_time_s - rec.start_time_s
    if abs(lag) > 0.5 / grf.rate_hz:
        raise FormatError(grf.path, f'forces start at {grf.start_time_s:.6g} s, the markers of'
                          f' {rec.path.name} at {rec.start_time_s:.6g} s: the two files must'
                          ' start together', field=start_field)
    if grf.up_axis != rec.up_axis:
        raise FormatError(grf.path, f'{"xyz"[grf.up_axis]} is up, in the markers of'
                          f' {rec.path.name} {"xyz"[rec.up_axis]}: both files must be in one'
                          ' lab frame', field='up axis')


# ----------------------------------------------------------------------------- Nexus CSV
def nexus_plates(rec: Recording, threshold_n: float = DEFAULT_LOAD_THRESHOLD_N
                 ) -> GroundReactions:
    """Force plate devices of a Nexus CSV recording (``<name> - Force.Fx`` ... analogs)."""
    path = rec.path
    names: list[str] = []
    for key in rec.analogs:
        dev, _, comp = key.rpartition('.')
        if dev.endswith(' - Force') and comp == 'Fx':
            names.append(dev[:-len(' - Force')])
    if not names or rec.analog_rate_hz is None:
        return GroundReactions(path=path, source='nexus_csv', rate_hz=rec.rate_hz,
                               point_rate_hz=rec.rate_hz, plates=[], first_frame=rec.first_frame,
                               threshold_n=threshold_n, message=f'no force plates in {path}')
    rate = float(rec.analog_rate_hz)
    ratio = rate / rec.rate_hz
    if abs(ratio - round(ratio)) > 1e-6 * ratio or round(ratio) < 1:
        raise FormatError(path, f'Devices rate {rate:g} Hz is not an integer multiple of the'
                          f' point rate {rec.rate_hz:g} Hz', field='Devices rate')
    up = np.zeros(3)
    up[rec.up_axis] = 1.0
    gr = GroundReactions(path=path, source='nexus_csv', rate_hz=rate, point_rate_hz=rec.rate_hz,
                         plates=[], up_axis=rec.up_axis, first_frame=rec.first_frame,
                         threshold_n=threshold_n, start_time_s=rec.start_time_s)
    gr.notes.append('Nexus CSV: the moment reference point is not in the file, so the free'
                    ' moment is not computed (NaN)')
    for number, name in enumerate(names, start=1):
        try:
            f = np.stack([rec.analogs[f'{name} - Force.F{c}'] for c in 'xyz'], axis=1)
            cop = np.stack([rec.analogs[f'{name} - CoP.C{c}'] for c in 'xyz'], axis=1) * 1e-3
        except KeyError as exc:
            raise FormatError(path, f"force plate '{name}' lacks column {exc}",
                              field='Devices') from None
        valid = np.all(np.isfinite(f), axis=1)
        fn = f @ up
        with np.errstate(invalid='ignore'):
            big = np.abs(fn) > threshold_n
        ok_cop = big & np.all(np.isfinite(cop), axis=1)
        if big.any() and not ok_cop[big].all():
            bad = np.flatnonzero(big & ~ok_cop)
            gr.issues.append(Exclusion(number, int(bad[0]) // int(round(ratio)),
                                       int(bad[-1]) // int(round(ratio)) + 1,
                                       'CoP missing while loaded',
                                       frame=rec.first_frame + int(bad[0]) // int(round(ratio))))
            valid &= ~(big & ~ok_cop)
        ref = np.nanmedian(cop[ok_cop], axis=0) if ok_cop.any() else np.zeros(3)
        moment = np.where(ok_cop[:, None], np.cross(np.nan_to_num(cop) - ref, f), 0.0)
        plate = PlateData(number=number, rate_hz=rate, force_n=f, moment_nm=moment, ref_m=ref,
                          normal=up.copy(), valid=valid, cop_m=f, free_moment_nm=f, loaded=valid,
                          has_free_moment=False, label=name)
        plate = _finish_plate(_normalise_direction(plate, threshold_n, gr.notes), threshold_n)
        gr.plates.append(plate)
    return gr


# ----------------------------------------------------------------------------- OpenSim .mot
def _mot_groups(path: Path, columns: list[str]) -> list[tuple[str, str | None, dict[str, int]]]:
    """[(group key, side or None, {'vx': col, ...})] from OpenSim external-load column names."""
    import re

    groups: dict[str, dict[str, int]] = {}
    sides: dict[str, str | None] = {}
    pat = re.compile(r'^(?:(?P<pre>[^_]+)_)?ground_(?P<kind>force|torque)_(?:(?P<mid>[lr])_)?'
                     r'(?P<comp>v[xyz]|p[xyz]|[xyz])$')
    for j, name in enumerate(columns):
        m = pat.match(name.strip())
        if not m:
            continue
        pre, mid = m.group('pre'), m.group('mid')
        key = f'{pre or ""}|{mid or ""}'
        side = {'l': 'left', 'r': 'right'}.get((mid or pre or '').lower())
        comp = m.group('comp')
        comp = ('t' + comp) if m.group('kind') == 'torque' else comp
        groups.setdefault(key, {})[comp] = j
        sides[key] = side
    out = []
    for key, cols in groups.items():
        missing = [c for c in ('vx', 'vy', 'vz', 'px', 'py', 'pz') if c not in cols]
        if missing:
            raise FormatError(path, f"external load '{key.strip('|')}' lacks ground_force_"
                              f"{missing[0]}", field=f'ground_force_{missing[0]}')
        out.append((key, sides[key], cols))
    return out


def load_mot_plates(path: Path, threshold_n: float = DEFAULT_LOAD_THRESHOLD_N
                    ) -> GroundReactions:
    """OpenSim external loads (see the module docstring); y is up, time from the file."""
    try:
        lines = path.read_text(encoding='utf-8-sig').splitlines()
    except UnicodeDecodeError as exc:
        raise FormatError(path, f'not a text .mot file (byte {exc.start} is not UTF-8)') from None
    try:
        end = next(i for i, ln in enumerate(lines) if ln.strip().lower() == 'endheader')
    except StopIteration:
        raise FormatError(path, "no 'endheader' line (not an OpenSim .mot)") from None
    if end + 1 >= len(lines):
        raise FormatError(path, 'no column names after endheader')
    columns = lines[end + 1].split('\t') if '\t' in lines[end + 1] else lines[end + 1].split()
    if not columns or columns[0].strip().lower() != 'time':
        raise FormatError(path, "first column must be 'time'", field='time')
    groups = _mot_groups(path, columns)
    if not groups:
        return GroundReactions(path=path, source='opensim_mot', rate_hz=0.0, point_rate_hz=None,
                               plates=[], up_axis=1, threshold_n=threshold_n,
                               message=f'no force plates in {path}')
    rows = []
    for k, ln in enumerate(lines[end + 2:]):
        if not ln.strip():
            continue
        cells = ln.split('\t') if '\t' in ln else ln.split()
        if len(cells) < len(columns):
            raise RecordingError(path, f'row has {len(cells)} fields, header has {len(columns)}',
                                 frame=k + 1)
        try:
            rows.append([float(c) for c in cells[:len(columns)]])
        except ValueError:
            raise RecordingError(path, 'value is not a number', frame=k + 1) from None
    if len(rows) < 2:
        raise FormatError(path, 'fewer than two data rows')
    data = np.asarray(rows)
    t = data[:, 0]
    steps = np.diff(t)
    if not np.all(np.isfinite(t)) or np.any(steps <= 0):
        bad = int(np.flatnonzero(~np.isfinite(steps) | (steps <= 0))[0]) + 1 \
            if np.all(np.isfinite(t)) else int(np.flatnonzero(~np.isfinite(t))[0])
        raise RecordingError(path, 'time not increasing', frame=bad + 1, field='time')
    rate = 1.0 / float(np.median(steps))
    if np.max(np.abs(steps - 1.0 / rate)) > 1e-3 / rate:
        raise RecordingError(path, 'time steps are not uniform', field='time')
    up = np.array([0.0, 1.0, 0.0])
    gr = GroundReactions(path=path, source='opensim_mot', rate_hz=rate, point_rate_hz=None,
                         plates=[], up_axis=1, threshold_n=threshold_n, start_time_s=float(t[0]))
    gr.notes.append(f'OpenSim loads start at t = {t[0]:g} s; y is up')
    for number, (key, side, cols) in enumerate(groups, start=1):
        f = data[:, [cols['vx'], cols['vy'], cols['vz']]]
        p = data[:, [cols['px'], cols['py'], cols['pz']]]
        tq = data[:, [cols[c] for c in ('tx', 'ty', 'tz')]] if all(
            c in cols for c in ('tx', 'ty', 'tz')) else np.zeros_like(f)
        valid = np.all(np.isfinite(f), axis=1) & np.all(np.isfinite(tq), axis=1)
        with np.errstate(invalid='ignore'):
            big = (f @ up) > threshold_n
        ok = big & np.all(np.isfinite(p), axis=1)
        ref = np.nanmedian(p[ok], axis=0) if ok.any() else np.zeros(3)
        ref[1] = float(np.nanmedian(p[ok, 1])) if ok.any() else 0.0
        moment = np.where(ok[:, None], np.cross(np.nan_to_num(p) - ref, f), 0.0) + \
            np.nan_to_num(tq)
        plate = PlateData(number=number, rate_hz=rate, force_n=f, moment_nm=moment, ref_m=ref,
                          normal=up.copy(), valid=valid, cop_m=f, free_moment_nm=f, loaded=valid,
                          side=side, label=key.strip('|'))
        plate = _finish_plate(_normalise_direction(plate, threshold_n, gr.notes), threshold_n)
        gr.plates.append(plate)
    return gr


# ----------------------------------------------------------------------------- feet
@dataclass
class SideLoad:
    """One foot's summed ground reaction at the point rate (NaN where not ``in_stance``)."""

    force_n: np.ndarray
    cop_m: np.ndarray
    free_moment_nm: np.ndarray
    in_stance: np.ndarray
    excluded: np.ndarray  # frames of a stance that was left out (see ``exclusions``)
    exclusions: list[Exclusion] = field(default_factory=list)
    events: list[GaitEvent] = field(default_factory=list)


@dataclass
class Contact:
    """A run of loaded point frames on one plate and whom it was given to (None: excluded)."""

    plate: int
    start: int
    stop: int
    side: str | None
    reason: str  # 'markers' / 'file', or why it was excluded


@dataclass
class FootLoads:
    """Per-side ground reactions at the point rate; ``sides['left']`` / ``['right']``."""

    path: Path
    rate_hz: float
    time_s: np.ndarray
    sides: dict[str, SideLoad]
    contacts: list[Contact]
    exclusions: list[Exclusion]
    events: list[GaitEvent]
    method: str
    message: str | None = None

    def __getitem__(self, side: str) -> SideLoad:
        return self.sides[side]


def _foot_inside(rec: Recording, geom: PlateGeometry, side: str, margin_m: float,
                 max_speed: float, max_height: float
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per frame for one foot: (on the plate, heel and toe inside, heel and toe present).

    *On the plate*: a foot marker inside the outline, slower than ``max_speed`` and at most
    ``max_height`` above the plate surface (a foot swinging over a loaded plate moves at 3-4 m/s
    on tests/data/vicon-pig-walk, the standing foot's slower marker at under 0.5 m/s and its toe
    marker under 0.1 m; on stairs a foot one step up projects onto the plate below).  *Inside*:
    projected on the plate plane only.
    """
    n = rec.n_frames
    ins = []
    slow = []
    present = np.ones(n, dtype=bool)
    for m in FOOT_MARKERS:
        name = SIDE_PREFIX[side] + m
        if name not in rec.markers:
            return np.zeros(n, bool), np.zeros(n, bool), np.zeros(n, bool)
        xyz = np.asarray(rec.markers[name])
        present &= np.all(np.isfinite(xyz), axis=1)
        ins.append(geom.inside(xyz, margin_m))
        speed = np.linalg.norm(np.gradient(xyz, axis=0), axis=1) * rec.rate_hz if n > 1 \
            else np.zeros(n)
        up = -geom.rotation[:, 2] if geom.rotation[rec.up_axis, 2] < 0 else geom.rotation[:, 2]
        height = (xyz - geom.centre_m) @ up
        with np.errstate(invalid='ignore'):
            slow.append((speed < max_speed) & (height < max_height) & (height > -max_height))
    stack = np.stack(ins)
    on = np.asarray((stack & np.stack(slow)).any(axis=0))
    return on, np.asarray(stack.all(axis=0)), present


def _supported_elsewhere(rec: Recording, plate: PlateData, others: Sequence[PlateData],
                         side: str, margin_m: float, max_height: float) -> np.ndarray:
    """Per frame: a heel or toe marker of ``side`` is outside ``plate``'s outline and low
    enough over something else to bear load -- the floor (the lowest plate surface, for plates
    set in the floor) or another plate's surface -- so part of the foot's load may go unmeasured.

    A marker outside the outline but high above whatever lies below it (a heel over the edge of
    a stair-tread plate, a step above the next one down) bears no load; that foot is still
    wholly on ``plate``.
    """
    n = rec.n_frames
    assert plate.geometry is not None
    up = np.zeros(3)
    up[rec.up_axis] = 1.0
    surfaces = [q.geometry for q in others if q.geometry is not None]
    floor = min([float(plate.geometry.centre_m @ up)] + [float(g.centre_m @ up) for g in surfaces])
    out = np.zeros(n, dtype=bool)
    for m in FOOT_MARKERS:
        name = SIDE_PREFIX[side] + m
        if name not in rec.markers:
            continue
        xyz = np.asarray(rec.markers[name])
        outside = ~plate.geometry.inside(xyz, margin_m) & np.all(np.isfinite(xyz), axis=1)
        with np.errstate(invalid='ignore'):
            low = (xyz @ up - floor) < max_height
            for g in surfaces:
                low |= g.inside(xyz, margin_m) & (np.abs(xyz @ up - float(g.centre_m @ up))
                                                  < max_height)
        out |= outside & low
    return out


def _foot_at_cop(rec: Recording, p: PlateData, side: str, max_dist: float, max_speed: float,
                 max_height: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """As :func:`_foot_inside` for a plate without outline: the foot is on the load when the COP
    is within ``max_dist`` (horizontally) of its heel-toe segment and the foot is slow and low."""
    n = rec.n_frames
    names = [SIDE_PREFIX[side] + m for m in FOOT_MARKERS]
    if not all(m in rec.markers for m in names):
        return np.zeros(n, bool), np.zeros(n, bool), np.zeros(n, bool)
    hee, toe = (np.asarray(rec.markers[m]) for m in names)
    up = p.normal
    present = np.all(np.isfinite(hee), axis=1) & np.all(np.isfinite(toe), axis=1)
    cop = p.cop_m[:n] if p.cop_m.shape[0] >= n else np.vstack(
        [p.cop_m, np.full((n - p.cop_m.shape[0], 3), np.nan)])

    def flat(v: np.ndarray) -> np.ndarray:
        return v - np.outer(v @ up, up)

    seg = flat(toe - hee)
    rel = flat(cop - hee)
    with np.errstate(invalid='ignore', divide='ignore'):
        u = np.clip(np.sum(rel * seg, axis=1) / np.sum(seg * seg, axis=1), 0.0, 1.0)
        dist = np.linalg.norm(rel - u[:, None] * seg, axis=1)
        slow = np.zeros(n, bool)
        for xyz in (hee, toe):
            speed = np.linalg.norm(np.gradient(xyz, axis=0), axis=1) * rec.rate_hz if n > 1 \
                else np.zeros(n)
            height = (xyz - cop) @ up
            slow |= (speed < max_speed) & (np.abs(height) < max_height)
        near = (dist < max_dist) & slow
    return near, near, present


def _crossing_time(vertical: np.ndarray, rate_hz: float, guess: int, rising: bool,
                   threshold_n: float) -> float | None:
    """Time (s from sample 0) of the threshold crossing nearest ``guess`` (analog samples)."""
    lo = max(guess - 2 * int(rate_hz), 1)
    hi = min(guess + 2 * int(rate_hz), vertical.size - 1)
    seg = vertical[lo - 1:hi + 1]
    above = seg > threshold_n
    if rising:
        k = np.flatnonzero(~above[:-1] & above[1:])
    else:
        k = np.flatnonzero(above[:-1] & ~above[1:])
    if k.size == 0:
        return None
    j = int(k[np.argmin(np.abs(k + lo - 1 - guess))])
    y0, y1 = seg[j], seg[j + 1]
    frac = (threshold_n - y0) / (y1 - y0) if y1 != y0 else 0.0
    return float((lo - 1 + j + frac) / rate_hz)


def assign_feet(rec: Recording, grf: GroundReactions | None = None,
                method: str = DEFAULT_POINT_RATE_METHOD, cutoff_hz: float | None = None,
                threshold_n: float | None = None, min_contact_s: float = DEFAULT_MIN_CONTACT_S,
                outline_margin_m: float = DEFAULT_OUTLINE_MARGIN_M,
                max_foot_speed_m_s: float = DEFAULT_MAX_FOOT_SPEED_M_S,
                max_foot_height_m: float = DEFAULT_MAX_FOOT_HEIGHT_M) -> FootLoads:
    """Per-foot ground reactions of ``rec`` at its point rate; see the module docstring.

    ``grf``: from :func:`load_ground_reactions` (loaded from ``rec`` when None), at the analog
    rate.  ``method``/``cutoff_hz``: as :meth:`GroundReactions.to_point_rate`.  Events: a heel
    strike at each accepted contact's rising threshold crossing and a toe off at its falling one
    (interpolated between analog samples), ``source='force'``; none where the contact touches
    the start or end of the data.
    """
    if grf is None:
        grf = load_ground_reactions(rec, **({} if threshold_n is None else
                                            {'threshold_n': threshold_n}))
    thr = grf.threshold_n if threshold_n is None else threshold_n
    n = rec.n_frames
    nan3 = np.full((n, 3), np.nan)
    empty_sides = {s: SideLoad(nan3.copy(), nan3.copy(), nan3.copy(), np.zeros(n, bool),
                               np.zeros(n, bool)) for s in SIDES}
    if grf.empty:
        return FootLoads(path=rec.path, rate_hz=rec.rate_hz, time_s=rec.time_s, sides=empty_sides,
                         contacts=[], exclusions=[], events=[], method=method,
                         message=grf.message or f'no force plates in {rec.path}')
    if grf.point_rate_hz is None:
        grf = replace(grf, point_rate_hz=rec.rate_hz)
    ratio = grf.rate_hz / rec.rate_hz
    if abs(ratio - round(ratio)) > 1e-6 * ratio or round(ratio) < 1:
        raise FormatError(rec.path, f'force rate {grf.rate_hz:g} Hz is not an integer multiple'
                          f' of the point rate {rec.rate_hz:g} Hz', field='ANALOG:RATE')
    if threshold_n is not None and threshold_n != grf.threshold_n:
        grf = replace(grf, threshold_n=thr,
                      plates=[_finish_plate(p, thr) for p in grf.plates])
    pr = grf.to_point_rate(method, cutoff_hz, n_frames=n)
    min_len = max(1, int(round(min_contact_s * rec.rate_hz)))
    contacts: list[Contact] = []
    exclusions: list[Exclusion] = []
    plate_issue: dict[int, list[Exclusion]] = {}
    for iss in grf.issues:
        plate_issue.setdefault(iss.plate, []).append(iss)
    accepted: dict[str, list[tuple[PlateData, int, int]]] = {s: [] for s in SIDES}
    bad_frames = {s: np.zeros(n, bool) for s in SIDES}
    events: list[GaitEvent] = []
    vertical: dict[int, np.ndarray] = {}  # per plate, at the analog rate, for the events

    def analog_vertical(p_an: PlateData) -> np.ndarray:
        if p_an.number not in vertical:
            v = p_an.vertical_n
            vertical[p_an.number] = np.where(np.isfinite(v), v, 0.0)
        return vertical[p_an.number]

    for p_an, p in zip(grf.plates, pr.plates):
        # a contact: a run of frames loaded or not known (invalid) on this plate; an invalid
        # frame could hide a load, so it joins the run and makes it excluded
        runs = _runs(p.loaded | ~p.valid)
        # the feet over this plate, per frame of the whole recording: computed once per plate
        # and side, not per contact (a 10-minute walk has hundreds of contacts per plate)
        if not runs or p.side is not None:
            info: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        elif p.geometry is None:  # no outline: the COP's foot
            info = {s: _foot_at_cop(rec, p, s, DEFAULT_COP_FOOT_DISTANCE_M,
                                    max_foot_speed_m_s, max_foot_height_m) for s in SIDES}
        else:
            info = {s: _foot_inside(rec, p.geometry, s, outline_margin_m, max_foot_speed_m_s,
                                    max_foot_height_m) for s in SIDES}
        elsewhere: dict[str, np.ndarray] = {}
        for a, b in runs:
            def exclude(reason: str, side: str | None, at: int | None = None,
                        mark: bool = True) -> None:
                ex = Exclusion(p.number, a, b, reason, side, rec.frame_number(
                    a if at is None else at))
                exclusions.append(ex)
                contacts.append(Contact(p.number, a, b, None, reason))
                for s in ((SIDES if side is None else (side,)) if mark else ()):
                    bad_frames[s][a:b] = True

            cands = [s for s in SIDES if s in info and info[s][0][a:b].any()]
            if not p.valid[a:b].all():
                at = a + int(np.flatnonzero(~p.valid[a:b])[0])
                why = '; '.join(i.reason for i in plate_issue.get(p.number, [])
                                if i.start < b and i.stop > a) or 'no valid force data'
                # the foot standing there, where the markers tell, else both feet
                who = p.side if p.side is not None else (cands[0] if len(cands) == 1 else None)
                exclude(why, who, at)
                continue
            if b - a < min_len:  # a brief touch or noise at the threshold: not a stance
                exclude(f'loaded for {b - a} frame(s) only (< {min_contact_s:g} s)', None,
                        mark=False)
                continue
            if p.side is not None:  # the file says which foot
                accepted[p.side].append((p, a, b))
                contacts.append(Contact(p.number, a, b, p.side, 'file'))
                continue
            any_l, any_r = info['left'][0][a:b], info['right'][0][a:b]
            if (any_l & any_r).any():
                exclude('both feet on the plate', None, a + int(np.flatnonzero(any_l & any_r)[0]))
                continue
            if len(cands) == 2:
                exclude('both feet on the plate, one after the other', None)
                continue
            if not cands:
                exclude('loaded, but no foot over the plate (foot markers outside the outline'
                        ' or missing)', None)
                continue
            side = cands[0]
            _, all_in, present = (v[a:b] for v in info[side])
            if not present.all():
                exclude(f'{SIDE_PREFIX[side]}HEE/{SIDE_PREFIX[side]}TOE missing', side,
                        a + int(np.flatnonzero(~present)[0]))
                continue
            if p.geometry is not None:
                if side not in elsewhere:
                    others = [q for q in pr.plates if q.number != p.number]
                    elsewhere[side] = _supported_elsewhere(rec, p, others, side, outline_margin_m,
                                                           max_foot_height_m)
                off = elsewhere[side][a:b]
                if off.any():
                    exclude('foot partly off the plate (heel or toe marker outside the outline,'
                            ' on the floor or another plate)', side,
                            a + int(np.flatnonzero(off)[0]))
                    continue
            elif not all_in.all():
                exclude('the COP leaves the foot (heel-toe line)', side,
                        a + int(np.flatnonzero(~all_in)[0]))
                continue
            accepted[side].append((p, a, b))
            contacts.append(Contact(p.number, a, b, side, 'markers'))
            vert = analog_vertical(p_an)
            if a > 0:
                t = _crossing_time(vert, grf.rate_hz, a * int(round(ratio)), True, thr)
                if t is not None:
                    events.append(GaitEvent(side, 'heel_strike', t, source='force'))
            if b < n and (b * int(round(ratio))) < vert.size:
                t = _crossing_time(vert, grf.rate_hz, (b - 1) * int(round(ratio)), False, thr)
                if t is not None:
                    events.append(GaitEvent(side, 'toe_off', t, source='force'))
    for c in contacts:  # file-assigned contacts give events too
        if c.reason == 'file' and c.side is not None:
            vert = analog_vertical(grf.plates[c.plate - 1])
            if c.start > 0:
                t = _crossing_time(vert, grf.rate_hz, c.start * int(round(ratio)), True, thr)
                if t is not None:
                    events.append(GaitEvent(c.side, 'heel_strike', t, source='force'))
            if c.stop < n:
                t = _crossing_time(vert, grf.rate_hz, (c.stop - 1) * int(round(ratio)), False,
                                   thr)
                if t is not None:
                    events.append(GaitEvent(c.side, 'toe_off', t, source='force'))
    events.sort(key=lambda e: e.t)
    sides: dict[str, SideLoad] = {}
    for s in SIDES:
        f_sum = np.zeros((n, 3))
        m_sum = np.zeros((n, 3))  # about the lab origin
        stance = np.zeros(n, bool)
        ref = None
        normal = None
        for p, a, b in accepted[s]:
            sl = slice(a, b)
            f = np.nan_to_num(p.force_n[sl])
            f_sum[sl] += f
            m_sum[sl] += np.nan_to_num(p.moment_nm[sl]) + np.cross(p.ref_m, f)
            stance[sl] = True
            ref = p.ref_m if ref is None else ref
            normal = p.normal if normal is None else normal
        stance &= ~bad_frames[s]
        cop = nan3.copy()
        free = nan3.copy()
        if ref is not None and normal is not None:
            m_ref = m_sum - np.cross(ref, f_sum)
            cop, free, _ = cop_and_free_moment(f_sum, m_ref, ref, normal, thr)
            if any(not p.has_free_moment for p, _, _ in accepted[s]):
                free = nan3.copy()
        f_out = np.where(stance[:, None], f_sum, np.nan)
        sides[s] = SideLoad(force_n=f_out, cop_m=np.where(stance[:, None], cop, np.nan),
                            free_moment_nm=np.where(stance[:, None], free, np.nan),
                            in_stance=stance, excluded=bad_frames[s].copy(),
                            exclusions=[e for e in exclusions if e.side in (s, None)],
                            events=[e for e in events if e.side == s])
    return FootLoads(path=rec.path, rate_hz=rec.rate_hz, time_s=rec.time_s, sides=sides,
                     contacts=contacts, exclusions=exclusions, events=events, method=method)


def summary_lines(loads: FootLoads) -> list[str]:
    """Lines for the command line: the no-plates message, each exclusion, the contacts used."""
    if loads.message:
        return [loads.message]
    out = [e.message() for e in loads.exclusions]
    for s in SIDES:
        k = sum(1 for c in loads.contacts if c.side == s)
        out.append(f'{s}: {k} stance(s) on force plates')
    return out


def plate_numbers(grf: GroundReactions) -> Sequence[int]:
    return [p.number for p in grf.plates]
