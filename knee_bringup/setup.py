"""Packaging for knee_bringup (ament_python; executables go to lib/knee_bringup for `ros2 run`)."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'knee_bringup'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/config', glob('config/*.yaml') + glob('config/*.xml')),
        ('share/' + PACKAGE + '/launch', glob('launch/*.launch.py')),
    ],
    package_data={PACKAGE: ['data/*', 'data/**/*']},
    include_package_data=True,
    zip_safe=True,
    maintainer='knee-sim team',
    maintainer_email='knee-sim@example.org',
    description='Launch, rosbag2 record/replay, reports, plots and the `knee` command line.',
    license='MIT',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'knee = knee_bringup.cli:main',
            'recorder_node = knee_bringup.recorder_node:main',
            'visualizer_node = knee_bringup.visualizer_node:main',
        ],
    },
)
