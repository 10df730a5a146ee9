import os

from setuptools import find_packages, setup

PACKAGE = 'gpc_controller'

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
    description='Generalized Predictive Control per joint, minimised by Newton-Raphson with input barriers or by the analytic law with RLS adaptation.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'gpc_node = gpc_controller.gpc_node:main',
        ],
    },
)
