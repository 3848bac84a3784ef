"""Packaging for knee_model (ament_python; executables go to lib/knee_model for `ros2 run`)."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'knee_model'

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
    description=('Planar knee linkage (cruciate four-bar, patella, quadriceps) and active orthosis: '
                 'kinematics, dynamics and the plant node.'),
    license='MIT',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'model_node = knee_model.model_node:main',
        ],
    },
)
