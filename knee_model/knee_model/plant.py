"""The plant the model node runs: knee (or knee + orthosis) integrated tick by tick.

Pure core module (no rclpy): command validation (finite, inside the model's input range, the last
valid command kept), the femur motion input from the thigh inclination stream (rate from the
message or differentiated, acceleration differentiated and low-passed with a scipy.signal
Butterworth filter run sample by sample), integration with :class:`knee_model.compiled.PlantStepper`
and the mapping of outputs to the JointState rows of docs/contract.md.

Every tick's sample is checked against the model's validity bounds (:mod:`knee_model.validity`):
:attr:`Plant.validity` counts the invalid ones, and :attr:`Plant.valid` says whether the last is.
A tick whose state is not finite is rejected: the plant keeps its last valid state (it never
reports a non-finite one), counts a violation and :attr:`Plant.nonfinite_ticks`.
"""
from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np
from scipy import signal

from knee_model import inputs
from knee_model.compiled import PlantStepper
from knee_model.dynamics import KneeDynamics
from knee_model.params import KneeParams
from knee_model.validity import ValidityLimits, ValidityMonitor

MODES = ('healthy', 'orthosis')
SIDES = ('left', 'right')

#: /knee/joint_states rows: (name, position output, velocity output or None, effort output or None)
KNEE_JOINTS: tuple[tuple[str, str, str | None, str | None], ...] = (
    ('knee_flexion', 'knee_flexion_rad', 'knee_flexion_rate_rad_s', 'knee_moment_nm'),
    ('patella_flexion', 'patella_flexion_rad', None, None),
    ('quadriceps', 'quadriceps_length_m', None, 'quadriceps_tension_n'),
    ('patellar_ligament', 'patellar_ligament_length_m', None, 'patellar_ligament_tension_n'),
    ('acl', 'acl_length_m', None, 'acl_tension_n'),
    ('pcl', 'pcl_length_m', None, 'pcl_tension_n'),
    ('tibia_ap_translation', 'tibia_ap_translation_m', None, None),
    # addition to the contract (docs/graph.md): position = plateau gap (m), effort = contact N
    ('tibiofemoral_contact', 'plateau_gap_m', None, 'contact_force_n'),
)
#: /orthosis/joint_states rows.
ORTHOSIS_JOINTS: tuple[tuple[str, str, str | None, str | None], ...] = (
    ('orthosis_hinge', 'hinge_angle_rad', 'hinge_rate_rad_s', 'hinge_torque_nm'),
    ('ball_screw', 'screw_length_m', 'screw_speed_m_s', 'screw_force_n'),
    ('motor', 'motor_angle_rad', 'motor_speed_rad_s', 'motor_torque_nm'),
    ('thigh_strap', 'thigh_strap_displacement_m', None, 'thigh_strap_force_n'),
    ('shank_strap', 'shank_strap_displacement_m', None, 'shank_strap_force_n'),
)


def joint_rows(outputs: dict[str, float], rows: tuple[tuple[str, str, str | None, str | None], ...]
               ) -> tuple[list[str], list[float], list[float], list[float]]:
    """Names, positions, velocities, efforts of JointState rows (missing values: 0.0)."""
    names, pos, vel, eff = [], [], [], []
    for name, p, v, e in rows:
        names.append(name)
        pos.append(float(outputs.get(p, 0.0)))
        vel.append(float(outputs.get(v, 0.0)) if v else 0.0)
        eff.append(float(outputs.get(e, 0.0)) if e else 0.0)
    return names, pos, vel, eff


class ThighInput:
    """The femur-motion signals of :mod:`knee_model.inputs` (``thigh_angle_rad``,
    ``thigh_rate_rad_s``, ``thigh_acc_rad_s2``) from thigh-inclination samples: :attr:`values`
    (name -> value) and :attr:`w` (the vector, in the declared order).

    The rate is taken from the sample when it carries one (JointState velocity), else it is the
    backward difference of the angle; the acceleration is the backward difference of the rate,
    low-passed by a 2nd-order Butterworth (``cutoff_hz``, scipy.signal, designed for the nominal
    ``rate_hz`` of the stream and run sample by sample).  Samples that go back in time or are not
    finite are rejected.
    """

    def __init__(self, cutoff_hz: float = 8.0, rate_hz: float = 100.0):
        self.b, self.a = signal.butter(2, cutoff_hz, fs=rate_hz)
        self._zi = signal.lfilter_zi(self.b, self.a) * 0.0
        self._last: tuple[float, float, float] | None = None   # t, angle, rate
        self.values: dict[str, float] = {'thigh_angle_rad': 0.0, 'thigh_rate_rad_s': 0.0,
                                         'thigh_acc_rad_s2': 0.0}
        self.w = inputs.vector(self.values, 'thigh input')

    def update(self, t_s: float, angle_rad: float, rate_rad_s: float | None = None) -> bool:
        """Feed one sample; False if rejected."""
        if not (math.isfinite(t_s) and math.isfinite(angle_rad)) or (
                rate_rad_s is not None and not math.isfinite(rate_rad_s)):
            return False
        if self._last is None:
            rate = 0.0 if rate_rad_s is None else float(rate_rad_s)
            self._last = (t_s, angle_rad, rate)
            self._set(angle_rad, rate, 0.0)
            return True
        t0, a0, r0 = self._last
        dt = t_s - t0
        if dt <= 0.0:
            return False
        rate = (angle_rad - a0) / dt if rate_rad_s is None else float(rate_rad_s)
        acc_raw = (rate - r0) / dt
        zi = self._zi
        if zi is not None and not np.any(zi):
            zi = signal.lfilter_zi(self.b, self.a) * acc_raw
        acc, zi = signal.lfilter(self.b, self.a, [acc_raw], zi=zi)
        if not math.isfinite(float(acc[0])):        # an overflowing difference: not a sample
            return False
        self._zi = zi
        self._last = (t_s, angle_rad, rate)
        self._set(angle_rad, rate, float(acc[0]))
        return True

    def _set(self, angle_rad: float, rate_rad_s: float, acc_rad_s2: float) -> None:
        self.values = {'thigh_angle_rad': float(angle_rad), 'thigh_rate_rad_s': float(rate_rad_s),
                       'thigh_acc_rad_s2': float(acc_rad_s2)}
        self.w = inputs.vector(self.values, 'thigh input')


@dataclass
class CommandCheck:
    """Result of a command: accepted or the reason it was rejected."""

    accepted: bool
    reason: str = ''


class Plant:
    """Knee model (healthy) or knee + orthosis (orthosis mode) integrated at ``integration_rate_hz``
    and read out at ``publish_rate_hz`` (one :meth:`advance` per publish period).

    The exogenous inputs (:mod:`knee_model.inputs`) are held in :attr:`w`, set by name through
    :meth:`set_inputs` (:attr:`input_names`: their declared order)."""

    input_names: tuple[str, ...] = inputs.NAMES

    def __init__(self, params: KneeParams | None, mode: str = 'healthy', integration_rate_hz: float = 1000.0,
                 publish_rate_hz: float = 250.0, initial_flexion_rad: float = 0.0873,
                 compile_c: bool = False, model: Any | None = None):
        if mode not in MODES:
            raise ValueError(f"mode '{mode}' not one of {', '.join(MODES)}")
        ratio = integration_rate_hz / publish_rate_hz
        if ratio < 1.0 - 1e-9:
            raise ValueError('integration_rate_hz must be >= publish_rate_hz')
        self.substeps = max(1, int(round(ratio)))
        self.dt_s = 1.0 / (publish_rate_hz * self.substeps)
        self.mode = mode
        if model is None:
            if mode == 'healthy':
                model = KneeDynamics(params)
            else:
                from knee_model.orthosis import OrthosisDynamics  # the other engineer's module, lazily
                model = OrthosisDynamics(params)
        self.model = model
        self.u_min, self.u_max = float(model.u_min), float(model.u_max)
        if tuple(getattr(model, 'exogenous_names', inputs.NAMES)) != inputs.NAMES or int(model.nw) != inputs.NW:
            raise ValueError(f'plant: the model {type(model).__name__} does not take the exogenous inputs '
                             f'of knee_model.inputs ({", ".join(inputs.NAMES)})')
        self.w = inputs.zeros()
        self.x = np.asarray(model.initial_state(float(initial_flexion_rad)), float)
        self.u = np.asarray(model.input_for_static(float(initial_flexion_rad), self.w), float).ravel()
        self.time_s = 0.0
        self.stepper = PlantStepper(model, self.substeps, compile_c=False)
        self.compile_note = 'casadi virtual machine'
        self._outputs: dict[str, float] = {}
        self.validity = ValidityMonitor(ValidityLimits.of_model(model))
        self.valid = True
        self.nonfinite_ticks = 0
        if compile_c:
            threading.Thread(target=self._compile, daemon=True, name='plant-compile').start()

    def reset(self, initial_flexion_rad: float, time_s: float = 0.0) -> None:
        """Start again at rest at ``initial_flexion_rad`` (the static input, femur as ``w``) at
        plant time ``time_s`` (the model node's lock-step mode: the first measured frame)."""
        q0 = float(initial_flexion_rad)
        if not math.isfinite(q0):
            raise ValueError(f'initial flexion {q0} rad is not finite')
        self.x = np.asarray(self.model.initial_state(q0), float)
        self.u = np.asarray(self.model.input_for_static(q0, self.w), float).ravel()
        self.time_s = float(time_s)
        self._outputs = self.initial_outputs()

    def initial_outputs(self) -> dict[str, float]:
        """The outputs at the current state before any :meth:`advance` (what ``knee simulate``
        gives the controller at its first step)."""
        return {k: float(v) for k, v in self.model.outputs(self.x, self.u, self.w).items()}

    def compile_now(self) -> str:
        """Build (or load from the on-disk cache) the C step now, blocking, and use it from the
        next :meth:`advance` (``knee simulate``: the same machine code the model node integrates
        with once its background build is in, so lock-step runs equal it bit for bit; the C
        build's last bits differ from the casadi VM's).  Returns :attr:`compile_note`."""
        self._compile()
        return self.compile_note

    def _compile(self) -> None:
        st = PlantStepper(self.model, self.substeps, compile_c=True)
        if st.compiled.compiled:
            self.stepper = st                   # atomic swap; the next advance uses it
        self.compile_note = st.compiled.note

    def set_inputs(self, values: Mapping[str, float]) -> None:
        """Hold the exogenous inputs ``values`` (signal name -> SI value, every declared signal,
        :func:`knee_model.inputs.vector`) from the next :meth:`advance`; a missing, unknown or
        non-finite signal is a :class:`knee_model.inputs.InputError` and the inputs are kept."""
        self.w = inputs.vector(values, 'plant inputs')

    def set_command(self, value: float) -> CommandCheck:
        """Accept a set-point (m) if finite and inside [u_min, u_max]; otherwise keep the last."""
        try:
            v = float(value)
        except (TypeError, ValueError):
            return CommandCheck(False, f'command {value!r} is not a number')
        if not math.isfinite(v):
            return CommandCheck(False, f'command {v} is not finite')
        if not self.u_min <= v <= self.u_max:
            return CommandCheck(False, f'command {v:.4f} m outside [{self.u_min:.4f}, {self.u_max:.4f}] m')
        self.u = np.array([v])
        return CommandCheck(True)

    def advance(self) -> dict[str, float]:
        """Integrate one publish period; returns the outputs at the new state (checked against
        the validity bounds: :attr:`valid`, :attr:`validity`).  A non-finite new state is
        rejected: the last valid state and its outputs are kept."""
        x, y = self.stepper.tick(self.x, self.u, self.w, self.dt_s)
        self.time_s += self.substeps * self.dt_s
        if not np.all(np.isfinite(x)):
            self.nonfinite_ticks += 1
            self.valid = self.validity.note(self.time_s, 'plant state not finite (tick rejected, '
                                            'last valid state kept)')
            return self._outputs
        self.x = x
        if self.mode == 'healthy':
            self._outputs = dict(zip(self.stepper.output_names, (float(v) for v in y)))
        else:
            self._outputs = self.model.outputs(self.x, self.u, self.w)
        self.valid = self.validity.check(self.time_s, self._outputs)
        return self._outputs

    @property
    def outputs(self) -> dict[str, float]:
        return self._outputs
