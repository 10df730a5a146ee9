import os
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'puma_sim'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={PACKAGE: ['py.typed']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        (os.path.join('share', PACKAGE), ['package.xml']),
        (os.path.join('share', PACKAGE, 'config'), sorted(glob(os.path.join('config', '*')))),
        (os.path.join('share', PACKAGE, 'urdf'), sorted(glob(os.path.join('urdf', '*.urdf')))),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='PUMA GPC maintainers',
    maintainer_email='maintainers@example.com',
    description='PUMA 560 rigid-body simulator node (Pinocchio forward dynamics) with lockstep and realtime stepping.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'puma_sim = puma_sim.sim_node:main',
            'puma_urdf = puma_sim.urdf:main',
            'robot_state_publisher = puma_sim.state_publisher_node:main',
        ],
    },
)
