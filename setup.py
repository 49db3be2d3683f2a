# SPDX-License-Identifier: Apache-2.0
"""Packaging of dynamic_predictor as an ament_python ROS 2 package (also pip-installable)."""

from glob import glob

from setuptools import find_packages, setup

package_name = 'dynamic_predictor'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(include=[package_name, package_name + '.*']),
    package_data={package_name: ['model/*.so']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
        ('share/' + package_name + '/config/robots', glob('config/robots/*')),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='dynamic_predictor developers',
    maintainer_email='dynamic-predictor@example.com',
    description='Hermite-Obreshkov-Pade dynamic predictor for legged robots (US 9,260,147).',
    license='Apache-2.0',
    python_requires='>=3.10',
    entry_points={
        'console_scripts': [
            'dynamic_predictor_node = dynamic_predictor.ros.node:main',
            'dynamic-predictor = dynamic_predictor.cli:main',
        ],
    },
)
