import os
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'trajectory_publisher'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={PACKAGE: ['py.typed']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        (os.path.join('share', PACKAGE), ['package.xml']),
        (os.path.join('share', PACKAGE, 'config'), sorted(glob(os.path.join('config', '*')))),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='PUMA GPC maintainers',
    maintainer_email='maintainers@example.com',
    description='Joint reference trajectory profiles and a latched JointTrajectory publisher node.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'trajectory_publisher = trajectory_publisher.publisher_node:main',
        ],
    },
)
