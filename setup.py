from glob import glob

from setuptools import find_packages, setup

package_name = 'robot_dynamics_ros'

setup(
    name=package_name,
    # Keep equal to <version> in package.xml (test/test_package_metadata.py checks it).
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', sorted(glob('config/*.yaml'))),
        ('share/' + package_name + '/launch', sorted(glob('launch/*.launch.py'))),
    ],
    # Like ros2 packages: runtime deps come from package.xml (colcon/rosdep) or from
    # requirements.txt (pip venv path), not from install_requires.
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='robot_dynamics_ros maintainers',
    maintainer_email='maintainers@robot-dynamics-ros.dev',
    description='Rigid-body dynamics for example-robot-data robots with Pinocchio, '
                'as an offline CLI and as ROS 2 nodes.',
    license='Apache-2.0',
    python_requires='>=3.11',
    extras_require={
        'test': ['pytest', 'hypothesis'],
    },
    entry_points={
        'console_scripts': [
            # Through tools/entry_points.py, which imports nothing heavy: a signal while
            # the libraries of a node load stops it quietly.
            'robot-dynamics = robot_dynamics_ros.tools.entry_points:robot_dynamics',
            'dynamics_node = robot_dynamics_ros.tools.entry_points:dynamics_node',
            'sim_node = robot_dynamics_ros.tools.entry_points:sim_node',
            'lifecycle_dynamics_node = '
            'robot_dynamics_ros.tools.entry_points:lifecycle_dynamics_node',
        ],
    },
)
