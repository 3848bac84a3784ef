"""The raw content a format reader returns, before units, aliases and gap filling."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

#: scale from a unit name found in a file to metres.
LENGTH_SCALE_TO_M: dict[str, float] = {'mm': 1e-3, 'cm': 1e-2, 'm': 1.0, 'dm': 0.1, 'in': 0.0254}


def length_scale(unit: str, path: str | Path, where: str) -> float:
    """Scale factor from ``unit`` (as written in the file) to metres; error names the field."""
    from knee_mocap.errors import FormatError

    key = unit.strip().lower().replace('millimeters', 'mm').replace('meters', 'm')
    # C3D character parameters are fixed-width: Peak Motus writes POINT:UNITS 'meters' cut to 4
    key = {'mete': 'm', 'meter': 'm', 'metre': 'm', 'metres': 'm'}.get(key, key)
    if key not in LENGTH_SCALE_TO_M:
        raise FormatError(path, f"unknown length unit '{unit}'", field=where)
    return LENGTH_SCALE_TO_M[key]


@dataclass
class RawEvent:
    """An event stored in the file: ``context`` 'Left'/'Right', label e.g. 'Foot Strike'."""

    context: str
    label: str
    time_s: float  # on the file's own clock (absolute, as stored)


@dataclass
class RawRecording:
    """What a reader found: marker trajectories in the file's units, NaN where missing."""

    path: Path
    fmt: str
    rate_hz: float
    first_frame: int  # 1-based frame number of the first sample (Vicon convention)
    markers: dict[str, np.ndarray]  # label -> (n, 3), file units, NaN = missing
    marker_scale_to_m: float
    time_s: np.ndarray | None = None  # (n,) if the file stores a time column
    frame_numbers: np.ndarray | None = None  # (n,) if the file stores frame numbers
    model_outputs: dict[str, np.ndarray] = field(default_factory=dict)  # (n, 3) file units
    analogs: dict[str, np.ndarray] = field(default_factory=dict)
    analog_rate_hz: float | None = None
    subject: dict[str, float] = field(default_factory=dict)  # PROCESSING values as stored
    subject_name: str | None = None
    events: list[RawEvent] = field(default_factory=list)
    up_axis: int | None = None  # 0/1/2 if the file says which lab axis is vertical
    trial: str | None = None  # the structure read, in a file holding several (MoCap Toolbox)

    @property
    def n_frames(self) -> int:
        for arr in self.markers.values():
            return int(arr.shape[0])
        for arr in self.model_outputs.values():
            return int(arr.shape[0])
        return 0 if self.time_s is None else int(self.time_s.shape[0])
