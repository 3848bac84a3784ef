"""What ``knee launch`` checks before it starts any node: the ``--params`` file and the recording.

A graph that starts with a bad value fails late and far from the cause (a node that cannot build
its MPC waits for the ready timeout; a generated file is named instead of the user's), so the
launcher validates its input first, exactly as ``knee simulate`` does, and every problem is one
line naming the user's file and field (``knee launch`` then exits 2, see :mod:`knee_bringup.cli`):

* :func:`check_params_file`: the file is YAML of ``node_name: ros__parameters: {...}`` sections;
  every section is a node of the graph (or ``/**``) and every name one that node declares, else
  the error names the nearest valid one (``modle_node`` -> ``model_node``, ``screw_leed_m`` ->
  ``screw_lead_m``);
* :func:`check_run_inputs`: the values, through the loaders ``knee simulate`` uses (controller
  parameters, knee and orthosis parameters, the subject's personalisation), and the recording:
  it loads, and it has knee angles for the side to simulate.

The parameter names of each node come from the node's own declarations
(:func:`node_parameter_names`), never from a copy.
"""
from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

from knee_model.params import (WILDCARD_SECTION, check_parameter_names, unknown_name_message)
from knee_model.plant import fits_orthosis


class _DeclaredNames:
    """Stands in for a node in a node's ``declare_parameter`` calls and keeps the names."""

    def __init__(self) -> None:
        self.names: list[str] = []

    def declare_parameter(self, name: str, *args: Any, **kwargs: Any) -> None:
        self.names.append(name)


def _declared(declare: Callable[[Any], None]) -> frozenset[str]:
    names = _DeclaredNames()
    declare(names)
    return frozenset(names.names)


def _mocap_names() -> frozenset[str]:
    from knee_mocap.mocap_node import make_node_class
    return _declared(make_node_class()._declare)  # type: ignore[attr-defined]


def _model_names() -> frozenset[str]:
    from knee_model.params import model_node_parameter_names
    return model_node_parameter_names()


def _controller_names() -> frozenset[str]:
    from knee_orthosis_ctrl.params import controller_node_parameter_names
    return controller_node_parameter_names()


def _recorder_names() -> frozenset[str]:
    from knee_bringup.recorder_node import declare_parameters
    return _declared(declare_parameters)


def _visualizer_names() -> frozenset[str]:
    from knee_bringup.visualizer_node import declare_parameters
    return _declared(declare_parameters)


#: node name -> the parameters it declares (each from the node's own declaration).
NODE_PARAMETER_NAMES: dict[str, Callable[[], frozenset[str]]] = {
    'mocap_node': _mocap_names,
    'model_node': _model_names,
    'controller_node': _controller_names,
    'recorder_node': _recorder_names,
    'visualizer_node': _visualizer_names,
}


def node_parameter_names(node: str) -> frozenset[str]:
    """The parameters the graph's node ``node`` declares (rclpy's own not included)."""
    return NODE_PARAMETER_NAMES[node]()


def check_params_file(path: Path, nodes: Sequence[str] = tuple(NODE_PARAMETER_NAMES)) -> None:
    """A ``--params`` file must be YAML of ``node_name: ros__parameters: {...}`` sections, one
    per node of ``nodes`` (or ``/**``), setting only parameters that node declares (``/**``:
    any node).  Raises ``OSError`` / ``ValueError``: one line naming the file and the key."""
    try:
        data = yaml.safe_load(path.read_text(encoding='utf-8'))
    except FileNotFoundError:
        raise FileNotFoundError(f'{path}: parameter file does not exist') from None
    except OSError as exc:
        raise type(exc)(f'{path}: cannot read the parameter file ({exc.strerror})') from None
    except yaml.YAMLError as exc:
        raise ValueError(f'{path}: not valid YAML ({str(exc).splitlines()[0]})') from None
    if not isinstance(data, dict) or not data:
        raise ValueError(f'{path}: expected node_name: ros__parameters: sections')
    sections = tuple(nodes) + (WILDCARD_SECTION,)
    for key, section in data.items():
        node = str(key).lstrip('/') if key != WILDCARD_SECTION else key
        if node not in sections:
            raise ValueError(unknown_name_message(str(path), 'node section', key, sections))
        if not isinstance(section, dict) or not isinstance(section.get('ros__parameters'), dict):
            raise ValueError(f"{path}: section '{key}' has no ros__parameters mapping")
        extra = sorted(set(section) - {'ros__parameters'})
        if extra:
            raise ValueError(f"{path}: {key}: unknown key {extra[0]!r} beside ros__parameters")
        params: Mapping[str, Any] = section['ros__parameters']
        if node == WILDCARD_SECTION:
            known = frozenset().union(*(node_parameter_names(n) for n in nodes))
        else:
            known = node_parameter_names(node)
        check_parameter_names(params, known, f'{path}: {key}')


def model_section_file(params: Path | None) -> Path | None:
    """``params`` if it sets model node parameters (the knee and orthosis loaders read it), else
    None (their package defaults)."""
    return params if params is not None and _has_model_section(params) else None


def _has_model_section(path: Path) -> bool:
    """Does the (checked) parameter file set model node parameters?"""
    data = yaml.safe_load(path.read_text(encoding='utf-8'))
    return isinstance(data, dict) and any(str(k).lstrip('/') == 'model_node' or
                                          k == WILDCARD_SECTION for k in data)


def check_run_inputs(mode: str, input_path: Path, side: str, params: Path | None,
                     subject: Any) -> None:
    """The values of the run, as ``knee simulate`` checks them before it simulates: the
    controller parameters, the knee (the subject's, if any: a ``knee subject`` file or a
    ``knee_model.subject.Subject``) and orthosis parameters of ``params``, and the recording
    ``input_path``, which must load and hold the knee of ``side``."""
    from knee_orthosis_ctrl.closed_loop import recording_subject
    from knee_orthosis_ctrl.params import load_controller_params
    load_controller_params(params, overrides={'mode': mode, 'side': side})
    model_path = model_section_file(params)
    subj: Any = None
    if subject is None:
        from knee_model.params import load_knee_params
        knee = load_knee_params(model_path)
    else:
        from knee_model.subject import as_subject, subject_knee_params
        subj = as_subject(subject)
        knee = subject_knee_params(subj, side, model_path)
    del knee
    if fits_orthosis(mode):
        from knee_model.orthosis import load_orthosis_params
        load_orthosis_params(model_path)
    check_recording(input_path, side, recording_subject(subj))


def check_recording(input_path: Path, side: str, subject: Mapping[str, Any] | None = None) -> None:
    """The recording loads as the mocap node reads it: an accelerometer log as such (its IMU
    stream, ``--measurement imu``), any other file as ``knee simulate`` reads it (markers to knee
    angles, with the subject's measurements), which must hold the knee of ``side``."""
    from knee_mocap.accel import is_accelerometer_log, read_accelerometer_log
    if is_accelerometer_log(input_path):
        from knee_mocap.virtual_imu import imu_knee_angles
        imu_knee_angles(read_accelerometer_log(input_path), default_side=side)
        return
    from knee_mocap.angles import compute_knee_angles
    from knee_mocap.recording import load_recording
    angles = compute_knee_angles(load_recording(input_path), **dict(subject or {}))
    if side not in angles.sides:
        raise ValueError(f'{input_path}: side {side!r} not in the recording (found '
                         f'{", ".join(angles.sides) or "none"})')
