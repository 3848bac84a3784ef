"""Launch the knee simulation graph with a full ROS 2 Jazzy install.

    ros2 launch knee_bringup knee.launch.py mode:=orthosis input:=/path/to/walk.c3d

GENERATED from knee_bringup/graph.py (the graph description `knee launch` also uses) by
`python -m knee_bringup.graph --write-launch`; do not edit by hand: knee_bringup/test/test_graph.py
fails when this file and graph.py disagree.  Unlike `knee launch`, this does not convert the bag
into timeseries.csv/summary.json afterwards: run `knee report` on a `knee launch` run for that.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch_ros.actions import Node

#: launch argument -> (type, default, description)
ARGUMENTS = {'mode': ('str', 'healthy', 'healthy | orthosis'),
 'input': ('str', '', 'recording to replay (empty: the bundled vicon-pig-walk C3D)'),
 'fast': ('bool',
          'true',
          'lock-step replay as fast as the graph keeps up, equal to knee simulate (false: at the '
          'recording rate); on /clock either way'),
 'lockstep': ('bool',
              'true',
              'fast mode in lock-step: each frame after the plant answered the last, the model '
              'and controller stepping on messages (docs/graph.md)'),
 'reference_file': ('str',
                    '',
                    'recording the controller previews over its horizon, as knee simulate does '
                    '(normally the input; empty: follow the live stream)'),
 'fast_rate_hz': ('float', '0.0', 'fast-mode pacing of the replay, frames/s (0: unlimited)'),
 'repeat': ('int',
            '1',
            'passes over the recording, back to back (a long session from a short recording)'),
 'bag_path': ('str', 'knee_bag', 'rosbag2 output directory (must not exist)'),
 'bag_format': ('str', 'mcap', 'rosbag2 storage: mcap | sqlite3'),
 'measurement': ('str', 'vicon', 'stream the controller follows: vicon | imu'),
 'side': ('str', 'left', 'knee of the recording to simulate: left | right'),
 'stance': ('bool',
            'false',
            "the foot's load at the ankle and the hip's motion in the plant and the MPC's preview "
            '(issue 9; as knee simulate --stance): the model node reads '
            "/mocap/<side>/ankle_wrench and the hip rows, the controller the input's kinetics"),
 'markers': ('bool', 'false', 'also start the RViz visualizer (MarkerArray on /knee/markers)'),
 'wait_for_subscribers': ('int',
                          '3',
                          'mocap starts once this many subscribers match its Vicon stream')}

#: measurement -> mode -> nodes (package, executable, name, parameter files, parameters with
#: ('$arg', NAME) for a launch argument, remappings; 'condition': the bool launch argument that
#: switches an optional node on)
GRAPH = {'vicon': {'healthy': [{'package': 'knee_bringup',
                        'executable': 'visualizer_node',
                        'name': 'visualizer_node',
                        'param_files': [],
                        'parameters': {'use_sim_time': True},
                        'remappings': [],
                        'condition': 'markers'},
                       {'package': 'knee_bringup',
                        'executable': 'recorder_node',
                        'name': 'recorder_node',
                        'param_files': [['knee_bringup', 'config/recorder.yaml']],
                        'parameters': {'use_sim_time': True,
                                       'bag_path': ('$arg', 'bag_path'),
                                       'storage_id': ('$arg', 'bag_format')},
                        'remappings': []},
                       {'package': 'knee_model',
                        'executable': 'model_node',
                        'name': 'model_node',
                        'param_files': [['knee_model', 'config/knee_model.yaml']],
                        'parameters': {'use_sim_time': True,
                                       'mode': 'healthy',
                                       'side': ('$arg', 'side'),
                                       'lockstep': ('$arg', 'lockstep'),
                                       'stance': ('$arg', 'stance'),
                                       'publish_rate_hz': 100.0,
                                       'initial_flexion_min_rad': -0.1745,
                                       'initial_flexion_max_rad': 2.0944},
                        'remappings': []},
                       {'package': 'knee_orthosis_ctrl',
                        'executable': 'controller_node',
                        'name': 'controller_node',
                        'param_files': [['knee_orthosis_ctrl', 'config/controller.yaml']],
                        'parameters': {'use_sim_time': True,
                                       'mode': 'healthy',
                                       'side': ('$arg', 'side'),
                                       'lockstep': ('$arg', 'lockstep'),
                                       'reference_file': ('$arg', 'reference_file'),
                                       'reference_repeat': ('$arg', 'repeat'),
                                       'stance': ('$arg', 'stance')},
                        'remappings': []},
                       {'package': 'knee_mocap',
                        'executable': 'mocap_node',
                        'name': 'mocap_node',
                        'param_files': [['knee_mocap', 'config/mocap_node.yaml']],
                        'parameters': {'use_sim_time': False,
                                       'input_file': ('$arg', 'input'),
                                       'fast': ('$arg', 'fast'),
                                       'fast_rate_hz': ('$arg', 'fast_rate_hz'),
                                       'publish_clock': True,
                                       'qos_depth': 1000,
                                       'lockstep': ('$arg', 'lockstep'),
                                       'lockstep_timeout_s': 5.0,
                                       'repeat': ('$arg', 'repeat'),
                                       'wait_for_subscribers': ('$arg', 'wait_for_subscribers'),
                                       'wait_for_node': 'recorder_node'},
                        'remappings': []}],
           'orthosis': [{'package': 'knee_bringup',
                         'executable': 'visualizer_node',
                         'name': 'visualizer_node',
                         'param_files': [],
                         'parameters': {'use_sim_time': True},
                         'remappings': [],
                         'condition': 'markers'},
                        {'package': 'knee_bringup',
                         'executable': 'recorder_node',
                         'name': 'recorder_node',
                         'param_files': [['knee_bringup', 'config/recorder.yaml']],
                         'parameters': {'use_sim_time': True,
                                        'bag_path': ('$arg', 'bag_path'),
                                        'storage_id': ('$arg', 'bag_format')},
                         'remappings': []},
                        {'package': 'knee_model',
                         'executable': 'model_node',
                         'name': 'model_node',
                         'param_files': [['knee_model', 'config/knee_model.yaml'],
                                         ['knee_model', 'config/orthosis.yaml']],
                         'parameters': {'use_sim_time': True,
                                        'mode': 'orthosis',
                                        'side': ('$arg', 'side'),
                                        'lockstep': ('$arg', 'lockstep'),
                                        'stance': ('$arg', 'stance'),
                                        'publish_rate_hz': 100.0,
                                        'initial_flexion_min_rad': 0.0,
                                        'initial_flexion_max_rad': 1.5708},
                         'remappings': []},
                        {'package': 'knee_orthosis_ctrl',
                         'executable': 'controller_node',
                         'name': 'controller_node',
                         'param_files': [['knee_orthosis_ctrl', 'config/controller.yaml']],
                         'parameters': {'use_sim_time': True,
                                        'mode': 'orthosis',
                                        'side': ('$arg', 'side'),
                                        'lockstep': ('$arg', 'lockstep'),
                                        'reference_file': ('$arg', 'reference_file'),
                                        'reference_repeat': ('$arg', 'repeat'),
                                        'stance': ('$arg', 'stance')},
                         'remappings': []},
                        {'package': 'knee_mocap',
                         'executable': 'mocap_node',
                         'name': 'mocap_node',
                         'param_files': [['knee_mocap', 'config/mocap_node.yaml']],
                         'parameters': {'use_sim_time': False,
                                        'input_file': ('$arg', 'input'),
                                        'fast': ('$arg', 'fast'),
                                        'fast_rate_hz': ('$arg', 'fast_rate_hz'),
                                        'publish_clock': True,
                                        'qos_depth': 1000,
                                        'lockstep': ('$arg', 'lockstep'),
                                        'lockstep_timeout_s': 5.0,
                                        'repeat': ('$arg', 'repeat'),
                                        'wait_for_subscribers': ('$arg', 'wait_for_subscribers'),
                                        'wait_for_node': 'recorder_node'},
                         'remappings': []}]},
 'imu': {'healthy': [{'package': 'knee_bringup',
                      'executable': 'visualizer_node',
                      'name': 'visualizer_node',
                      'param_files': [],
                      'parameters': {'use_sim_time': True},
                      'remappings': [],
                      'condition': 'markers'},
                     {'package': 'knee_bringup',
                      'executable': 'recorder_node',
                      'name': 'recorder_node',
                      'param_files': [['knee_bringup', 'config/recorder.yaml']],
                      'parameters': {'use_sim_time': True,
                                     'bag_path': ('$arg', 'bag_path'),
                                     'storage_id': ('$arg', 'bag_format')},
                      'remappings': []},
                     {'package': 'knee_model',
                      'executable': 'model_node',
                      'name': 'model_node',
                      'param_files': [['knee_model', 'config/knee_model.yaml']],
                      'parameters': {'use_sim_time': True,
                                     'mode': 'healthy',
                                     'side': ('$arg', 'side'),
                                     'lockstep': ('$arg', 'lockstep'),
                                     'stance': ('$arg', 'stance'),
                                     'publish_rate_hz': 100.0,
                                     'initial_flexion_min_rad': -0.1745,
                                     'initial_flexion_max_rad': 2.0944},
                      'remappings': []},
                     {'package': 'knee_orthosis_ctrl',
                      'executable': 'controller_node',
                      'name': 'controller_node',
                      'param_files': [['knee_orthosis_ctrl', 'config/controller.yaml']],
                      'parameters': {'use_sim_time': True,
                                     'mode': 'healthy',
                                     'side': ('$arg', 'side'),
                                     'lockstep': ('$arg', 'lockstep'),
                                     'reference_file': ('$arg', 'reference_file'),
                                     'reference_repeat': ('$arg', 'repeat'),
                                     'stance': ('$arg', 'stance')},
                      'remappings': [['/mocap/vicon/joint_states', '/mocap/imu/joint_states']]},
                     {'package': 'knee_mocap',
                      'executable': 'mocap_node',
                      'name': 'mocap_node',
                      'param_files': [['knee_mocap', 'config/mocap_node.yaml']],
                      'parameters': {'use_sim_time': False,
                                     'input_file': ('$arg', 'input'),
                                     'fast': ('$arg', 'fast'),
                                     'fast_rate_hz': ('$arg', 'fast_rate_hz'),
                                     'publish_clock': True,
                                     'qos_depth': 1000,
                                     'lockstep': ('$arg', 'lockstep'),
                                     'lockstep_timeout_s': 5.0,
                                     'repeat': ('$arg', 'repeat'),
                                     'wait_for_subscribers': ('$arg', 'wait_for_subscribers'),
                                     'wait_for_node': 'recorder_node'},
                      'remappings': []}],
         'orthosis': [{'package': 'knee_bringup',
                       'executable': 'visualizer_node',
                       'name': 'visualizer_node',
                       'param_files': [],
                       'parameters': {'use_sim_time': True},
                       'remappings': [],
                       'condition': 'markers'},
                      {'package': 'knee_bringup',
                       'executable': 'recorder_node',
                       'name': 'recorder_node',
                       'param_files': [['knee_bringup', 'config/recorder.yaml']],
                       'parameters': {'use_sim_time': True,
                                      'bag_path': ('$arg', 'bag_path'),
                                      'storage_id': ('$arg', 'bag_format')},
                       'remappings': []},
                      {'package': 'knee_model',
                       'executable': 'model_node',
                       'name': 'model_node',
                       'param_files': [['knee_model', 'config/knee_model.yaml'],
                                       ['knee_model', 'config/orthosis.yaml']],
                       'parameters': {'use_sim_time': True,
                                      'mode': 'orthosis',
                                      'side': ('$arg', 'side'),
                                      'lockstep': ('$arg', 'lockstep'),
                                      'stance': ('$arg', 'stance'),
                                      'publish_rate_hz': 100.0,
                                      'initial_flexion_min_rad': 0.0,
                                      'initial_flexion_max_rad': 1.5708},
                       'remappings': []},
                      {'package': 'knee_orthosis_ctrl',
                       'executable': 'controller_node',
                       'name': 'controller_node',
                       'param_files': [['knee_orthosis_ctrl', 'config/controller.yaml']],
                       'parameters': {'use_sim_time': True,
                                      'mode': 'orthosis',
                                      'side': ('$arg', 'side'),
                                      'lockstep': ('$arg', 'lockstep'),
                                      'reference_file': ('$arg', 'reference_file'),
                                      'reference_repeat': ('$arg', 'repeat'),
                                      'stance': ('$arg', 'stance')},
                       'remappings': [['/mocap/vicon/joint_states', '/mocap/imu/joint_states']]},
                      {'package': 'knee_mocap',
                       'executable': 'mocap_node',
                       'name': 'mocap_node',
                       'param_files': [['knee_mocap', 'config/mocap_node.yaml']],
                       'parameters': {'use_sim_time': False,
                                      'input_file': ('$arg', 'input'),
                                      'fast': ('$arg', 'fast'),
                                      'fast_rate_hz': ('$arg', 'fast_rate_hz'),
                                      'publish_clock': True,
                                      'qos_depth': 1000,
                                      'lockstep': ('$arg', 'lockstep'),
                                      'lockstep_timeout_s': 5.0,
                                      'repeat': ('$arg', 'repeat'),
                                      'wait_for_subscribers': ('$arg', 'wait_for_subscribers'),
                                      'wait_for_node': 'recorder_node'},
                       'remappings': []}]}}


def _value(value, context):
    if isinstance(value, tuple) and value[:1] == ('$arg',):
        kind = ARGUMENTS[value[1]][0]
        text = context.launch_configurations[value[1]]
        if kind == 'bool':
            return text.lower() in ('1', 'true', 'yes')
        if kind == 'float':
            return float(text)
        return int(text) if kind == 'int' else text
    return value


def _nodes(context):
    measurement = context.launch_configurations['measurement']
    mode = context.launch_configurations['mode']
    if measurement not in GRAPH or mode not in GRAPH[measurement]:
        raise RuntimeError(f'knee.launch.py: unknown mode {mode!r} / '
                           f'measurement {measurement!r}')
    actions = []
    for spec in GRAPH[measurement][mode]:
        if 'condition' in spec and not _value(('$arg', spec['condition']), context):
            continue
        files = [os.path.join(get_package_share_directory(pkg), rel)
                 for pkg, rel in spec['param_files']]
        params = {key: _value(value, context) for key, value in spec['parameters'].items()}
        params = {key: value for key, value in params.items() if value != ''}
        actions.append(Node(package=spec['package'], executable=spec['executable'],
                            name=spec['name'], output='screen', emulate_tty=True,
                            parameters=files + [params],
                            remappings=[tuple(r) for r in spec['remappings']]))
    return actions


def generate_launch_description():
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=text)
         for name, (_, default, text) in ARGUMENTS.items()]
        + [OpaqueFunction(function=_nodes)])
