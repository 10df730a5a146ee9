import os
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'gpc_bringup'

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
    description='Experiment launcher, parameter files, MCAP recorder node, offline engine and report of the PUMA 560 GPC stack.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'gpc_experiment = gpc_bringup.experiment:main',
            'gpc_report = gpc_bringup.report:main',
            'mcap_recorder = gpc_bringup.recorder_node:main',
            'gpc_nominal_models = gpc_bringup.nominal_models:main',
            'gpc_param = gpc_bringup.param_client:main',
            'foxglove_bridge = gpc_bringup.foxglove_bridge:main',
            'gpc_param_docs = gpc_bringup.param_docs:main',
            'gpc_results = gpc_bringup.results_doc:main',
        ],
    },
)
