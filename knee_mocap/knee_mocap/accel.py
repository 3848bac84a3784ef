"""ADXL335 accelerometers on an Arduino 10-bit ADC: counts -> m/s², calibration and log files.

The thesis (section 4.3, Table 4.4; docs/anchors.md "The original study") used three
GY-61 boards (ADXL335, ±3 g, 300 mV/g at 3 V, ratiometric, zero-g at Vs/2) on an Arduino Mega 2560.
The sensor model here follows the ADXL335 data sheet (Analog Devices, Rev. B):

* output ``V = Vs/2 + a_g · S(Vs)`` with ``S(Vs) = 0.300 V/g · Vs / 3 V`` (sensitivity and zero-g
  level are ratiometric to the supply ``Vs``),
* noise density 150 µg/√Hz (x, y) and 300 µg/√Hz (z), typical,
* output bandwidth set by the filter capacitors: ``f_-3dB = 5 µF / C``; the GY-61 board fits
  0.1 µF, i.e. 50 Hz.

The Arduino ADC converts ``counts = floor(V · 2^bits / Vref)`` (0 … 2^bits − 1).  With the board's
AREF pin tied to the sensor supply the reading is ratiometric and independent of the supply value.

Accelerometer log files (CSV) are described in ``docs/accelerometers.md``; :func:`read_accelerometer_log`
reads them.  This module is pure (no rclpy).
"""
from __future__ import annotations

import csv
import io
import math
import re
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import yaml

#: standard gravity, m/s² (CGPM 1901); used to convert g to m/s² everywhere in knee_mocap.
STANDARD_GRAVITY_M_S2: float = 9.80665

#: first line of an accelerometer log written by this package (used for format detection).
LOG_MAGIC: str = '# knee_mocap accelerometer log'

#: units a log may declare for its acceleration columns, with the factor to m/s².
LOG_UNITS: dict[str, float | None] = {
    'counts': None,            # raw ADC counts: converted with the sensor and ADC parameters
    'm/s^2': 1.0,
    'm/s2': 1.0,
    'g': STANDARD_GRAVITY_M_S2,
}

AXES: tuple[str, str, str] = ('x', 'y', 'z')


class AccelerometerLogError(ValueError):
    """A bad accelerometer log or parameter file; the message names the file, line and column."""


@dataclass(frozen=True)
class Adxl335Params:
    """ADXL335 sensor parameters (typical values of the data sheet, Rev. B)."""

    supply_v: float = 3.3
    """Supply voltage Vs (the GY-61 regulates to 3.3 V)."""
    sensitivity_v_per_g_at_3v: float = 0.300
    """Sensitivity at Vs = 3 V (thesis Table 4.4; data sheet 270-330 mV/g)."""
    sensitivity_reference_supply_v: float = 3.0
    """Supply at which ``sensitivity_v_per_g_at_3v`` is specified (ratiometric scaling)."""
    zero_g_fraction_of_supply: float = 0.5
    """Zero-g output as a fraction of Vs (Vs/2)."""
    range_g: float = 3.0
    """Full-scale range, ±g (the output clips beyond about ±3.6 g; modelled as clip at range)."""
    noise_density_xy_g_per_sqrt_hz: float = 150e-6
    """Noise density of the x and y axes, g/√Hz rms."""
    noise_density_z_g_per_sqrt_hz: float = 300e-6
    """Noise density of the z axis, g/√Hz rms."""
    bandwidth_hz: float = 50.0
    """Output bandwidth set by the 0.1 µF filter capacitors of the GY-61 board."""

    @property
    def sensitivity_v_per_g(self) -> float:
        """Sensitivity at the actual supply (ratiometric), V/g."""
        return self.sensitivity_v_per_g_at_3v * self.supply_v / self.sensitivity_reference_supply_v

    @property
    def zero_g_v(self) -> float:
        """Zero-g output voltage at the actual supply, V."""
        return self.zero_g_fraction_of_supply * self.supply_v

    def noise_rms_g(self) -> np.ndarray:
        """Per-axis rms noise over the output bandwidth (brick-wall ×1.57 for a 1-pole RC), g."""
        enbw = self.bandwidth_hz * math.pi / 2.0
        dens = np.array([self.noise_density_xy_g_per_sqrt_hz, self.noise_density_xy_g_per_sqrt_hz,
                         self.noise_density_z_g_per_sqrt_hz])
        return dens * math.sqrt(enbw)


@dataclass(frozen=True)
class AdcParams:
    """Arduino ADC parameters (ATmega2560: 10-bit successive approximation)."""

    adc_bits: int = 10
    """ADC resolution, bits."""
    adc_reference_v: float = 3.3
    """ADC reference (AREF tied to the sensor's 3.3 V supply: ratiometric)."""

    @property
    def full_scale_counts(self) -> int:
        """Number of ADC codes (1024 for 10 bits)."""
        return 2 ** self.adc_bits

    @property
    def volts_per_count(self) -> float:
        """One LSB in volts."""
        return self.adc_reference_v / self.full_scale_counts


@dataclass(frozen=True)
class AccelerometerParams:
    """Sensor + ADC: everything needed to turn counts into m/s²."""

    sensor: Adxl335Params = field(default_factory=Adxl335Params)
    adc: AdcParams = field(default_factory=AdcParams)

    @property
    def counts_per_g(self) -> float:
        """Nominal ADC counts per g."""
        return self.sensor.sensitivity_v_per_g / self.adc.volts_per_count

    @property
    def zero_g_counts(self) -> float:
        """Nominal ADC reading at 0 g (as a real number, the mid-point of the code)."""
        return self.sensor.zero_g_v / self.adc.volts_per_count

    def nominal_calibration(self) -> 'Calibration':
        """Calibration from the data-sheet values (no per-unit correction)."""
        return Calibration(offset_counts=np.full(3, self.zero_g_counts),
                           counts_per_g=np.full(3, self.counts_per_g))


@dataclass(frozen=True)
class Calibration:
    """Per-axis zero-g offset (counts) and scale (counts per g) of one three-axis sensor."""

    offset_counts: np.ndarray
    counts_per_g: np.ndarray

    def to_m_s2(self, counts: np.ndarray) -> np.ndarray:
        """Convert ``(n, 3)`` ADC counts to specific force in m/s² (sensor axes).

        A code ``c`` stands for the centre of its input interval, ``c + 0.5`` LSB (the AVR ADC
        truncates), so the quantisation error is ±0.5 LSB without bias.
        """
        c = np.asarray(counts, dtype=float) + 0.5
        return (c - self.offset_counts) / self.counts_per_g * STANDARD_GRAVITY_M_S2


def counts_to_m_s2(counts: np.ndarray, params: AccelerometerParams | None = None,
                   calibration: Calibration | None = None) -> np.ndarray:
    """ADC counts ``(n, 3)`` -> m/s², with a per-unit calibration or the nominal parameters."""
    cal = calibration if calibration is not None else (params or AccelerometerParams()).nominal_calibration()
    return cal.to_m_s2(counts)


def m_s2_to_counts(acc_m_s2: np.ndarray, params: AccelerometerParams | None = None,
                   rng: np.random.Generator | None = None,
                   calibration: Calibration | None = None) -> np.ndarray:
    """Simulate the sensor + ADC: specific force ``(n, 3)`` m/s² -> integer ADC counts.

    Adds the data-sheet white noise over the output bandwidth when ``rng`` is given, clips to the
    sensor range and to the ADC codes and quantises like the AVR ADC (truncation).  A ``calibration``
    (per-unit offset/scale) models a sensor that differs from the nominal one.
    """
    p = params or AccelerometerParams()
    a_g = np.asarray(acc_m_s2, dtype=float) / STANDARD_GRAVITY_M_S2
    if a_g.ndim != 2 or a_g.shape[1] != 3:
        raise ValueError(f'acceleration must be (n, 3), got shape {a_g.shape}')
    if rng is not None:
        a_g = a_g + rng.standard_normal(a_g.shape) * p.sensor.noise_rms_g()
    a_g = np.clip(a_g, -p.sensor.range_g, p.sensor.range_g)
    cal = calibration if calibration is not None else p.nominal_calibration()
    real_counts = cal.offset_counts + a_g * cal.counts_per_g
    return np.clip(np.floor(real_counts), 0, p.adc.full_scale_counts - 1).astype(np.int64)


def calibrate_still(counts: np.ndarray, params: AccelerometerParams | None = None,
                    gravity_axis: str = '+z') -> Calibration:
    """Zero-g offsets from a still period with a known axis pointing up.

    The sensor reads +1 g along the axis pointing up (specific force opposes gravity) and 0 g on the
    other two.  Scales stay nominal (one pose cannot separate offset and scale on the vertical axis;
    use :func:`calibrate_poses` for that).  ``counts`` is the ``(n, 3)`` still period.
    """
    p = params or AccelerometerParams()
    m = re.fullmatch(r'([+-])([xyz])', gravity_axis)
    if m is None:
        raise ValueError(f"gravity_axis must be one of '+x', '-x', '+y', ..., got {gravity_axis!r}")
    c = np.asarray(counts, dtype=float)
    if c.ndim != 2 or c.shape[1] != 3 or c.shape[0] < 2:
        raise ValueError(f'still period must be (n>=2, 3) counts, got shape {c.shape}')
    expected_g = np.zeros(3)
    expected_g[AXES.index(m.group(2))] = 1.0 if m.group(1) == '+' else -1.0
    scale = np.full(3, p.counts_per_g)
    # floor() quantisation biases the mean reading by -0.5 count
    offset = c.mean(axis=0) + 0.5 - expected_g * scale
    return Calibration(offset_counts=offset, counts_per_g=scale)


def calibrate_poses(still_means_counts: np.ndarray,
                    params: AccelerometerParams | None = None) -> Calibration:
    """Per-axis offset and scale from the mean readings of >= 6 still poses (|f| = 1 g in each).

    Least squares on ``sum_i ((c_i - o_i)/s_i)^2 = 1`` (scipy.optimize.least_squares), started from
    the nominal parameters.  Poses should cover ± each axis (e.g. the six faces of a cube).
    """
    from scipy.optimize import least_squares

    p = params or AccelerometerParams()
    c = np.asarray(still_means_counts, dtype=float) + 0.5
    if c.ndim != 2 or c.shape[1] != 3 or c.shape[0] < 6:
        raise ValueError(f'need the mean counts of >= 6 still poses as (k, 3), got shape {c.shape}')

    def residual(z: np.ndarray) -> np.ndarray:
        return np.sqrt(np.sum(((c - z[:3]) / z[3:]) ** 2, axis=1)) - 1.0

    z0 = np.concatenate([np.full(3, p.zero_g_counts), np.full(3, p.counts_per_g)])
    sol = least_squares(residual, z0, x_scale=np.concatenate([np.full(3, 10.0), np.full(3, 10.0)]))
    if not sol.success:
        raise ValueError(f'pose calibration did not converge: {sol.message}')
    return Calibration(offset_counts=sol.x[:3], counts_per_g=sol.x[3:])


def find_still_period(acc_m_s2: np.ndarray, rate_hz: float, window_s: float = 1.0,
                      max_std_m_s2: float = 0.15) -> tuple[int, int]:
    """The first window (start, stop sample) where every axis varies less than ``max_std_m_s2``.

    Raises ``ValueError`` if the recording holds no such still period.
    """
    a = np.asarray(acc_m_s2, dtype=float)
    w = max(2, int(round(window_s * rate_hz)))
    if a.shape[0] < w:
        raise ValueError(f'recording ({a.shape[0]} samples) is shorter than the still window ({w})')
    from numpy.lib.stride_tricks import sliding_window_view
    std = sliding_window_view(a, w, axis=0).std(axis=-1).max(axis=1)
    ok = np.flatnonzero(std < max_std_m_s2)
    if ok.size == 0:
        raise ValueError(f'no still period of {window_s} s with per-axis std < {max_std_m_s2} m/s² '
                         f'(smallest was {std.min():.3f} m/s²)')
    return int(ok[0]), int(ok[0] + w)


# ----------------------------------------------------------------------------------------- params
def params_from_mapping(values: Mapping[str, Any], source: str = '<mapping>') -> AccelerometerParams:
    """Build :class:`AccelerometerParams` from flat unit-named keys (``supply_v``, ``adc_bits``, ...).

    Unknown keys raise ``ValueError`` naming the key and ``source``.
    """
    sensor_names = {f.name for f in fields(Adxl335Params)}
    adc_names = {f.name for f in fields(AdcParams)}
    s_kw: dict[str, float] = {}
    a_kw: dict[str, Any] = {}
    for key, val in values.items():
        try:
            if key in sensor_names:
                s_kw[key] = float(val)
            elif key in adc_names:
                a_kw[key] = int(val) if key == 'adc_bits' else float(val)
            else:
                raise AccelerometerLogError(f'{source}: unknown accelerometer parameter {key!r}')
        except (TypeError, ValueError) as exc:
            if isinstance(exc, AccelerometerLogError):
                raise
            raise AccelerometerLogError(f'{source}: parameter {key!r} is not a number: {val!r}') from None
    p = AccelerometerParams(sensor=replace(Adxl335Params(), **s_kw), adc=replace(AdcParams(), **a_kw))
    _check_params(p, source)
    return p


def _check_params(p: AccelerometerParams, source: str) -> None:
    s, a = p.sensor, p.adc
    checks = [
        (0.5 <= s.supply_v <= 6.0, 'supply_v', s.supply_v),
        (0.0 < s.sensitivity_v_per_g_at_3v < 3.0, 'sensitivity_v_per_g_at_3v', s.sensitivity_v_per_g_at_3v),
        (0.0 < s.zero_g_fraction_of_supply < 1.0, 'zero_g_fraction_of_supply', s.zero_g_fraction_of_supply),
        (0.0 < s.range_g <= 100.0, 'range_g', s.range_g),
        (s.bandwidth_hz > 0.0, 'bandwidth_hz', s.bandwidth_hz),
        (1 <= a.adc_bits <= 24, 'adc_bits', a.adc_bits),
        (0.1 <= a.adc_reference_v <= 6.0, 'adc_reference_v', a.adc_reference_v),
    ]
    for ok, name, val in checks:
        if not ok:
            raise AccelerometerLogError(f'{source}: accelerometer parameter {name} out of range: {val}')


def load_accelerometer_params(path: str | Path | None = None, node_name: str = 'mocap_node',
                              key: str = 'accel') -> AccelerometerParams:
    """Load the parameters from a ROS-style YAML (``node_name: ros__parameters: accel: {...}``).

    ``path=None`` returns the data-sheet defaults.
    """
    if path is None:
        return AccelerometerParams()
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text(encoding='utf-8'))
    except yaml.YAMLError as exc:
        raise AccelerometerLogError(f'{path}: not valid YAML ({exc.__class__.__name__})') from None
    try:
        section = doc[node_name]['ros__parameters'][key]
    except (KeyError, TypeError):
        raise AccelerometerLogError(f'{path}: missing {node_name}.ros__parameters.{key}') from None
    if not isinstance(section, Mapping):
        raise AccelerometerLogError(f'{path}: {node_name}.ros__parameters.{key} is not a mapping')
    return params_from_mapping(section, source=str(path))


# -------------------------------------------------------------------------------------------- logs
@dataclass
class AccelerometerLog:
    """An accelerometer recording: per sensor, specific force in the sensor frame, m/s²."""

    path: Path
    rate_hz: float
    time_s: np.ndarray
    acc_m_s2: dict[str, np.ndarray]
    unit: str
    """The unit declared in the file (``counts``, ``m/s^2`` or ``g``)."""
    counts: dict[str, np.ndarray] | None = None
    """Raw ADC counts when the file holds counts."""
    params: AccelerometerParams | None = None
    """Sensor/ADC parameters used for counts files."""
    metadata: dict[str, str] = field(default_factory=dict)

    @property
    def sensors(self) -> tuple[str, ...]:
        """Sensor names in file order (``thigh``, ``shank``, ...)."""
        return tuple(self.acc_m_s2)


def sniff_accelerometer_log(head: str) -> bool:
    """True if the text at the start of a file looks like an accelerometer log (content, not name)."""
    for line in head.splitlines():
        s = line.strip()
        if not s:
            continue
        if s.lower().startswith(LOG_MAGIC):
            return True
        if s.startswith('#'):
            continue
        cols = [c.strip().lower() for c in s.split(',')]
        return bool(cols) and cols[0] in ('time_s', 'time_ms') and len(cols) >= 4 and all(
            re.fullmatch(r'[a-z0-9]+_[xyz]', c) for c in cols[1:])
    return False


#: how much of a file :func:`is_accelerometer_log` reads, bytes.
SNIFF_BYTES = 4096


def is_accelerometer_log(path: str | Path) -> bool:
    """:func:`sniff_accelerometer_log` on the start of the file ``path``."""
    with open(path, 'rb') as fh:
        head = fh.read(SNIFF_BYTES)
    return sniff_accelerometer_log(head.decode('utf-8', errors='replace'))


def _parse_header(lines: list[str], path: Path) -> tuple[dict[str, str], int]:
    meta: dict[str, str] = {}
    i = 0
    while i < len(lines) and (lines[i].startswith('#') or not lines[i].strip()):
        text = lines[i][1:].strip() if lines[i].startswith('#') else ''
        if ':' in text:
            k, v = text.split(':', 1)
            meta[k.strip().lower()] = v.strip()
        i += 1
    return meta, i


def read_accelerometer_log(path: str | Path, params: AccelerometerParams | None = None,
                           calibration: Mapping[str, Calibration] | None = None,
                           unit: str | None = None) -> AccelerometerLog:
    """Read an accelerometer CSV log (see ``docs/accelerometers.md``).

    Layout: optional ``# key: value`` header lines (``unit``, ``rate_hz`` and any sensor/ADC
    parameter such as ``supply_v``, ``adc_bits``), a column header ``time_s`` (or ``time_ms``)
    followed by ``<sensor>_x, <sensor>_y, <sensor>_z`` triples, then one row per sample.

    ``unit`` (``counts``, ``m/s^2``, ``g``) is taken from the file's ``# unit:`` line; a file without
    one needs the ``unit`` argument.  Counts are converted with ``calibration[sensor]`` when given,
    else with ``params`` (or the header's parameters, or the data-sheet defaults).
    Errors raise :class:`AccelerometerLogError` naming the file, line and column.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding='utf-8')
    except UnicodeDecodeError:
        raise AccelerometerLogError(f'{path}: not a text accelerometer log (not UTF-8)') from None
    lines = text.splitlines()
    meta, first = _parse_header(lines, path)
    if first >= len(lines):
        raise AccelerometerLogError(f'{path}: empty accelerometer log (no column header)')
    header = [c.strip() for c in lines[first].split(',')]
    header_lc = [c.lower() for c in header]
    if header_lc[0] not in ('time_s', 'time_ms'):
        raise AccelerometerLogError(f'{path}: line {first + 1}: first column must be time_s or time_ms, '
                                    f'got {header[0]!r}')
    sensors: list[str] = []
    cols = header_lc[1:]
    if len(cols) == 0 or len(cols) % 3:
        raise AccelerometerLogError(f'{path}: line {first + 1}: expected <sensor>_x,_y,_z column triples '
                                    f'after the time column, got {len(cols)} columns')
    for k in range(0, len(cols), 3):
        names = cols[k:k + 3]
        m = re.fullmatch(r'(.+)_x', names[0])
        if m is None or names[1] != f'{m.group(1)}_y' or names[2] != f'{m.group(1)}_z':
            raise AccelerometerLogError(f'{path}: line {first + 1}: columns {header[k + 1:k + 4]} are not '
                                        f'a <sensor>_x,<sensor>_y,<sensor>_z triple')
        if m.group(1) in sensors:
            raise AccelerometerLogError(f'{path}: line {first + 1}: sensor {m.group(1)!r} appears twice')
        sensors.append(m.group(1))

    declared = (unit or meta.get('unit', '')).strip().lower().replace('²', '^2')
    if not declared:
        raise AccelerometerLogError(f'{path}: no unit declared (add a "# unit: counts|m/s^2|g" line)')
    if declared not in LOG_UNITS:
        raise AccelerometerLogError(f'{path}: unit {declared!r} not one of {sorted(LOG_UNITS)}')

    rows = list(csv.reader(io.StringIO('\n'.join(lines[first + 1:]))))
    data = np.full((len(rows), len(header)), np.nan)
    n = 0
    for r, row in enumerate(rows):
        line_no = first + 2 + r
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != len(header):
            raise AccelerometerLogError(f'{path}: line {line_no}: {len(row)} fields, header has {len(header)}')
        for c, cell in enumerate(row):
            try:
                data[n, c] = float(cell)
            except ValueError:
                raise AccelerometerLogError(f'{path}: line {line_no}, column {header[c]}: '
                                            f'not a number: {cell!r}') from None
            if not math.isfinite(data[n, c]):
                raise AccelerometerLogError(f'{path}: line {line_no}, column {header[c]}: '
                                            f'not finite: {cell!r}')
        n += 1
    data = data[:n]
    if n < 2:
        raise AccelerometerLogError(f'{path}: fewer than 2 samples')
    t = data[:, 0] * (1e-3 if header_lc[0] == 'time_ms' else 1.0)
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        raise AccelerometerLogError(f'{path}: sample {bad[0] + 1}: time not increasing '
                                    f'({t[bad[0]]} -> {t[bad[0] + 1]} s)')
    if 'rate_hz' in meta:
        try:
            rate = float(meta['rate_hz'])
        except ValueError:
            raise AccelerometerLogError(f'{path}: header rate_hz is not a number: {meta["rate_hz"]!r}') from None
    else:
        rate = float((n - 1) / (t[-1] - t[0]))
    if not (rate > 0 and math.isfinite(rate)):
        raise AccelerometerLogError(f'{path}: rate_hz must be positive, got {rate}')

    acc: dict[str, np.ndarray] = {}
    counts: dict[str, np.ndarray] | None = None
    used_params: AccelerometerParams | None = None
    factor = LOG_UNITS[declared]
    if factor is None:
        param_keys = {f.name for f in fields(Adxl335Params)} | {f.name for f in fields(AdcParams)}
        header_params = {k: v for k, v in meta.items() if k in param_keys}
        used_params = params if params is not None else params_from_mapping(header_params, str(path))
        counts = {}
        top = used_params.adc.full_scale_counts - 1
        for k, s in enumerate(sensors):
            block = data[:, 1 + 3 * k:4 + 3 * k]
            out = np.flatnonzero((block < 0) | (block > top) | (block != np.round(block)))
            if out.size:
                r, c = divmod(int(out[0]), 3)
                raise AccelerometerLogError(f'{path}: sample {r}, column {s}_{AXES[c]}: {block[r, c]} is not an '
                                            f'ADC count 0..{top}')
            counts[s] = block.astype(np.int64)
            cal = (calibration or {}).get(s)
            acc[s] = counts_to_m_s2(block, used_params, cal)
    else:
        for k, s in enumerate(sensors):
            acc[s] = data[:, 1 + 3 * k:4 + 3 * k] * factor
    return AccelerometerLog(path=path, rate_hz=rate, time_s=t, acc_m_s2=acc, unit=declared,
                            counts=counts, params=used_params, metadata=meta)


def write_accelerometer_log(path: str | Path, time_s: np.ndarray, data: Mapping[str, np.ndarray],
                            unit: str = 'counts', rate_hz: float | None = None,
                            params: AccelerometerParams | None = None) -> Path:
    """Write a log that :func:`read_accelerometer_log` reads back (counts as integers)."""
    path = Path(path)
    if unit not in LOG_UNITS:
        raise ValueError(f'unit {unit!r} not one of {sorted(LOG_UNITS)}')
    t = np.asarray(time_s, dtype=float)
    out = [LOG_MAGIC, f'# unit: {unit}']
    if rate_hz is not None:
        out.append(f'# rate_hz: {rate_hz:.9g}')
    if unit == 'counts':
        p = params or AccelerometerParams()
        for f in fields(Adxl335Params):
            out.append(f'# {f.name}: {getattr(p.sensor, f.name)!r}')
        for f in fields(AdcParams):
            out.append(f'# {f.name}: {getattr(p.adc, f.name)!r}')
    header = ['time_s'] + [f'{s}_{a}' for s in data for a in AXES]
    out.append(','.join(header))
    blocks = [np.asarray(v) for v in data.values()]
    for b in blocks:
        if b.shape != (t.size, 3):
            raise ValueError(f'each sensor must be ({t.size}, 3), got {b.shape}')
    fmt = '{:d}' if unit == 'counts' else '{:.6f}'
    for i in range(t.size):
        vals = [fmt.format(int(v) if unit == 'counts' else float(v)) for b in blocks for v in b[i]]
        out.append(f'{t[i]:.6f},' + ','.join(vals))
    path.write_text('\n'.join(out) + '\n', encoding='utf-8')
    return path


def calibrate_log_still(log: AccelerometerLog, gravity_axis: str = '+y', window_s: float = 1.0,
                        max_std_m_s2: float = 0.15) -> tuple[AccelerometerLog, dict[str, Calibration]]:
    """Per-sensor zero-g offsets from the first still period of a counts log (e.g. quiet standing).

    With the sensors' ``y`` axes along the segments, standing puts ``+y`` up; the calibration then
    also absorbs a small mounting tilt, so standing reads as 0 inclination.  Returns the log with
    recalibrated m/s² (counts unchanged) and the calibrations.
    """
    if log.counts is None:
        raise ValueError(f'{log.path}: still calibration needs a counts log, this one is in {log.unit}')
    p = log.params or AccelerometerParams()
    cals: dict[str, Calibration] = {}
    acc: dict[str, np.ndarray] = {}
    for name, c in log.counts.items():
        try:
            i0, i1 = find_still_period(log.acc_m_s2[name], log.rate_hz, window_s, max_std_m_s2)
        except ValueError as exc:
            raise ValueError(f'{log.path}: sensor {name}: {exc}') from None
        cals[name] = calibrate_still(c[i0:i1], p, gravity_axis=gravity_axis)
        acc[name] = cals[name].to_m_s2(c)
    return replace(log, acc_m_s2=acc), cals
