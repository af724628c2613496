from glob import glob

from setuptools import find_packages, setup

package_name = 'rvcal_ros'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*', 'bench']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml') + glob('config/*.urdf')),
        ('share/' + package_name + '/launch', glob('launch/*.py')),
    ],
    # what runs (test/test_dependencies.py reads the imports); ROS packages: package.xml
    install_requires=['setuptools', 'numpy', 'scipy', 'pyyaml', 'mcap', 'zstandard', 'lz4',
                      'matplotlib', 'lxml', 'urdfdom-py', 'pytransform3d'],
    zip_safe=True,
    maintainer='rvcal maintainers',
    maintainer_email='maintainers@rvcal.invalid',
    description='Closed-loop ball-bar kinematic calibration for ROS 2',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'rvcal = rvcal_ros.cli:main',
            'rvcal_recorder = rvcal_ros.nodes.recorder:main',
            'rvcal_calibrator = rvcal_ros.nodes.calibrator:main',
            'rvcal_sim_arm = rvcal_ros.nodes.sim_arm:main',
            'rvcal_compensator = rvcal_ros.nodes.compensator:main',
        ],
    },
)
