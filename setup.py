# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""ament_python build of ccpr_ros: console scripts land in lib/ccpr_ros for `ros2 run`."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'ccpr_ros'

NODES = ['trajectory_generator', 'inverse_kinematics', 'pd_controller', 'sim_plant', 'can_driver',
         'sim_can', 'teleop_joy', 'look_at']
TOOLS = {
    'ccpr_bringup': 'ccpr_ros.tools.bringup:main',
    'ccpr_goto': 'ccpr_ros.tools.goto:main',
    'ccpr_scenario': 'ccpr_ros.tools.scenario:main',
    'ccpr_workspace': 'ccpr_ros.tools.workspace:main',
    'ccpr_demo': 'ccpr_ros.tools.demo:main',
    'ccpr_drive_emulator': 'ccpr_ros.tools.drive_emulator:main',
    'ccpr_foxglove': 'ccpr_ros.tools.live_view:main',
    'ccpr_record': 'ccpr_ros.tools.record:main',
    'ccpr_replay': 'ccpr_ros.tools.replay:main',
    'ccpr_ctl': 'ccpr_ros.tools.ctl:main',
    'ccpr_preflight': 'ccpr_ros.tools.preflight:main',
}

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['tests', 'tests.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml', 'LICENSE', 'CHANGELOG.rst']),
        ('share/' + PACKAGE + '/config',
         glob('config/*.yaml') + glob('config/*.json') + glob('config/*.rviz')
         + glob('config/*.xml')),
        ('share/' + PACKAGE + '/config/scenarios', glob('config/scenarios/*.yaml')),
        ('share/' + PACKAGE + '/launch', glob('launch/*.launch.py')),
    ],
    install_requires=['setuptools'],
    # `colcon test` runs pytest only when the package declares it as a test dependency (else it
    # falls back to unittest, which finds nothing here); the versions are in requirements.txt.
    extras_require={'test': ['pytest', 'pytest-timeout', 'websockets']},
    zip_safe=True,
    maintainer='ccpr_ros maintainers',
    maintainer_email='maintainers@users.noreply.ccprros.example',
    description='ROS 2 node suite for a four-cable camera robot (CCPR): model, sim and CAN '
                'driver.',
    license='Apache-2.0',
    python_requires='>=3.10',
    entry_points={
        'console_scripts': [f'{name} = ccpr_ros.nodes.{name}:main' for name in NODES]
        + [f'{name} = {target}' for name, target in TOOLS.items()],
    },
)
