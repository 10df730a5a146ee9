import os

from setuptools import find_packages, setup

PACKAGE = 'gpc_msgs_py'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={PACKAGE: ['py.typed']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        (os.path.join('share', PACKAGE), ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='PUMA GPC maintainers',
    maintainer_email='maintainers@example.com',
    description='Interface contract of the PUMA 560 GPC stack: joint and topic names, QoS profiles, typed message helpers, trajectory sampling and rosbag2 MCAP I/O, on standard interfaces only.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'bag_reindex = gpc_msgs_py.bag.reindex:main',
        ],
    },
)
