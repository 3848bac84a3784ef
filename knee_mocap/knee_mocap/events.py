"""Gait events from markers (Zeni et al. 2008) and cycle segmentation / time normalisation.

Zeni JA, Richards JG, Higginson JS (2008) "Two simple methods for determining gait events during
treadmill and overground walking using kinematic data", Gait & Posture 27:710-714: heel strike
at the maxima of the heel's anterior position relative to the sacrum (mid-PSIS), toe off at the
minima of the toe's anterior position relative to the sacrum.

On the Vicon sample the Zeni heel maximum comes ~5 frames (50 ms) before Vicon's foot strike (the
heel peaks forward while still in the air), so by default (``method='zeni_fva'``) each Zeni heel
strike is refined to the following minimum of the foot centre's vertical velocity (mid heel-toe;
the foot-velocity algorithm of O'Connor CM, Thorpe SK, O'Malley MJ, Vaughan CL (2007) Gait &
Posture 25:469-474) within ``refine_window_s``.  ``method='zeni'`` gives the unrefined events.

Core module: no rclpy.
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # only for annotations: recording imports this module
    from knee_mocap.recording import Recording

SIDES = ('left', 'right')
#: Plug-in Gait label prefix per side (``LKNE``, ``RKNE`` ...).
SIDE_PREFIX = {'left': 'L', 'right': 'R'}
EVENTS = ('heel_strike', 'toe_off')
#: where an event comes from: force plates, marker trajectories, or stored in the file.
EVENT_SOURCES = ('force', 'markers', 'file')


@dataclass(frozen=True)
class GaitEvent:
    """A gait event: ``side`` 'left'/'right', ``event`` 'heel_strike'/'toe_off', time ``t`` s.

    ``source`` (optional, one of ``EVENT_SOURCES``) says where it comes from; it is not part of
    the ``/mocap/events`` JSON (:meth:`as_dict`), which stays as the contract defines it.
    """

    side: str
    event: str
    t: float
    source: str | None = None

    def __post_init__(self) -> None:
        if self.side not in SIDES:
            raise ValueError(f"GaitEvent side must be 'left' or 'right', got {self.side!r}")
        if self.event not in EVENTS:
            raise ValueError("GaitEvent event must be 'heel_strike' or 'toe_off',"
                             f' got {self.event!r}')
        if self.source is not None and self.source not in EVENT_SOURCES:
            raise ValueError(f"GaitEvent source must be one of {', '.join(EVENT_SOURCES)},"
                             f' got {self.source!r}')

    def as_dict(self) -> dict[str, object]:
        """The contract's JSON form for ``/mocap/events``."""
        return {'side': self.side, 'event': self.event, 't': float(self.t)}


def full_cycles(events: list[GaitEvent], side: str) -> list[tuple[float, float]]:
    """Consecutive heel strikes of ``side`` -> ``[(t0, t1), ...]`` complete gait cycles."""
    hs = sorted(e.t for e in events if e.side == side and e.event == 'heel_strike')
    return [(a, b) for a, b in zip(hs[:-1], hs[1:]) if b > a]


def _sacrum(markers: Mapping[str, np.ndarray]) -> np.ndarray:
    if 'SACR' in markers:
        return np.asarray(markers['SACR'])
    return 0.5 * (np.asarray(markers['LPSI']) + np.asarray(markers['RPSI']))


def _extremum_time(rec: Recording, work: np.ndarray, k: int) -> float:
    """Time of the maximum of ``work`` at frame ``k``, parabolic interpolation between frames."""
    if 0 < k < len(work) - 1 and np.isfinite(work[k - 1]) and np.isfinite(work[k + 1]):
        y0, y1, y2 = work[k - 1], work[k], work[k + 1]
        den = y0 - 2 * y1 + y2
        frac = 0.5 * (y0 - y2) / den if den != 0 else 0.0
        return float(rec.time_s[k] + float(np.clip(frac, -0.5, 0.5)) / rec.rate_hz)
    return float(rec.time_s[k])


EVENT_METHODS = ('zeni_fva', 'zeni')


def detect_events(rec: Recording, cutoff_hz: float | None = None, order: int | None = None,
                  min_cycle_s: float = 0.6, min_prominence_m: float = 0.05,
                  sides: tuple[str, ...] | None = None, method: str = 'zeni_fva',
                  refine_window_s: float = 0.15) -> list[GaitEvent]:
    """Heel strikes and toe offs from markers by Zeni et al. (2008), both sides.

    Heel strike: maxima of ``(HEE - sacrum) . forward``; toe off: minima of
    ``(TOE - sacrum) . forward`` where *forward* is the pelvis's anterior axis on the floor
    (sacrum = SACR or mid-PSIS).  Extrema are found with ``scipy.signal.find_peaks`` at least
    ``min_cycle_s`` apart and ``min_prominence_m`` prominent, after the zero-phase low-pass
    (defaults from config/mocap.yaml).  An extremum on the recording's first or last valid frame
    is not an event.  Markers missing (long gaps) -> no event there.  ``method``: see the module
    docstring.
    """
    if method not in EVENT_METHODS:
        raise ValueError(f"event method '{method}' not one of {', '.join(EVENT_METHODS)}")
    from scipy.signal import find_peaks

    from knee_mocap.angles import sagittal_forward
    from knee_mocap.errors import MarkerError
    from knee_mocap.filters import DEFAULT_CUTOFF_HZ, DEFAULT_ORDER, lowpass

    cutoff_hz = DEFAULT_CUTOFF_HZ if cutoff_hz is None else cutoff_hz
    order = DEFAULT_ORDER if order is None else order
    markers = rec.markers
    for name in ('LASI', 'RASI'):
        markers[name]  # MarkerError names the file and the marker
    if 'SACR' not in markers and not ('LPSI' in markers and 'RPSI' in markers):
        raise MarkerError(rec.path, 'event detection needs the sacrum (SACR or LPSI+RPSI)',
                          marker='SACR')
    up = np.zeros(3)
    up[rec.up_axis] = 1.0
    fwd = sagittal_forward(markers, up, rec.n_frames)
    sacrum = _sacrum(markers)
    distance = max(1, int(round(min_cycle_s * rec.rate_hz)))
    out: list[GaitEvent] = []
    sides = sides or tuple(s for s in SIDES if SIDE_PREFIX[s] + 'HEE' in markers
                           and SIDE_PREFIX[s] + 'TOE' in markers)
    for side in sides:
        p = SIDE_PREFIX[side]
        for marker, kind, sign in ((p + 'HEE', 'heel_strike', 1.0), (p + 'TOE', 'toe_off', -1.0)):
            rel = np.sum((np.asarray(markers[marker]) - sacrum) * fwd, axis=1)
            sig = lowpass(rel, rec.rate_hz, cutoff_hz, order) if cutoff_hz else rel
            finite = np.isfinite(sig)
            work = np.where(finite, sign * sig, -np.inf)
            peaks, _ = find_peaks(work, distance=distance, prominence=min_prominence_m)
            if kind == 'heel_strike' and method == 'zeni_fva':
                centre = 0.5 * (np.asarray(markers[p + 'HEE']) + np.asarray(markers[p + 'TOE']))
                height = centre @ up
                if cutoff_hz:
                    height = lowpass(height, rec.rate_hz, cutoff_hz, order)
                neg_vz = -np.gradient(height, 1.0 / rec.rate_hz)
                win = max(2, int(round(refine_window_s * rec.rate_hz)))
            for k in peaks:
                if not (0 < k < len(sig) - 1 and finite[k - 1] and finite[k + 1]):
                    continue
                if kind == 'heel_strike' and method == 'zeni_fva':
                    seg = neg_vz[k:k + win + 1]
                    if not np.all(np.isfinite(seg)) or seg.size < 3:
                        continue
                    j = k + int(np.argmax(seg))
                    if j == k + seg.size - 1:
                        continue  # no minimum inside the window: not a foot landing
                    out.append(GaitEvent(side, kind, _extremum_time(rec, neg_vz, j),
                                              'markers'))
                else:
                    out.append(GaitEvent(side, kind, _extremum_time(rec, work, k),
                                              'markers'))
    out.sort(key=lambda e: e.t)
    return out


def match_events(detected: list[GaitEvent], reference: list[GaitEvent], tolerance_s: float
                 ) -> list[tuple[GaitEvent, GaitEvent]]:
    """Pairs (reference, nearest detected of the same side and kind within ``tolerance_s``)."""
    pairs = []
    for ref in reference:
        cands = [d for d in detected if d.side == ref.side and d.event == ref.event]
        if not cands:
            continue
        best = min(cands, key=lambda d: abs(d.t - ref.t))
        if abs(best.t - ref.t) <= tolerance_s:
            pairs.append((ref, best))
    return pairs


def normalise_cycles(time_s: np.ndarray, signal: np.ndarray, cycles: list[tuple[float, float]],
                     n_points: int = 101, valid: np.ndarray | None = None) -> np.ndarray:
    """Resample ``signal`` over each cycle to ``n_points`` samples of 0-100 % of the cycle.

    Returns ``(len(cycles), n_points)``; a cycle with any invalid/NaN sample inside is NaN
    (over-long gaps are never bridged).  Linear interpolation (``numpy.interp``).
    """
    pct = np.linspace(0.0, 1.0, n_points)
    out = np.full((len(cycles), n_points), np.nan)
    ok = np.isfinite(signal) if valid is None else (np.isfinite(signal) & valid)
    for k, (t0, t1) in enumerate(cycles):
        inside = (time_s >= t0 - 1e-9) & (time_s <= t1 + 1e-9)
        if t0 < time_s[0] - 1e-9 or t1 > time_s[-1] + 1e-9 or not ok[inside].all():
            continue
        lo = max(int(np.searchsorted(time_s, t0)) - 1, 0)
        hi = min(int(np.searchsorted(time_s, t1)) + 1, len(time_s) - 1)
        if not ok[lo:hi + 1].all():
            continue
        out[k] = np.interp(t0 + pct * (t1 - t0), time_s[lo:hi + 1], signal[lo:hi + 1])
    return out
