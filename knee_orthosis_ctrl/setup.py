"""Packaging for knee_orthosis_ctrl (ament_python; executables go to lib/knee_orthosis_ctrl for `ros2 run`)."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'knee_orthosis_ctrl'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/config', glob('config/*.yaml')),
        ('share/' + PACKAGE + '/launch', glob('launch/*.launch.py')),
    ],
    package_data={PACKAGE: ['data/*', 'data/**/*']},
    include_package_data=True,
    zip_safe=True,
    maintainer='knee-sim team',
    maintainer_email='knee-sim@example.org',
    description=('Model-predictive control (casadi) of the quadriceps or the orthosis ball screw, '
                 'with a safety supervisor.'),
    license='MIT',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'controller_node = knee_orthosis_ctrl.controller_node:main',
        ],
    },
)
