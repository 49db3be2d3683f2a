# SPDX-License-Identifier: Apache-2.0
"""Packaging of dynamic_predictor as an ament_python ROS 2 package (also pip-installable).

The compiled kernel (``dynamic_predictor.model._kernel``, sources ``kernel/*.cpp``) is an
extension module built by CMake through ``scripts/build_kernel.sh`` for the interpreter that
runs this file: ``colcon build`` (``setup.py build``/``develop``), ``pip install`` and
``pip install -e`` all compile it, so an installed node never lacks it.
"""

from glob import glob
import os
import subprocess
import sys

from setuptools import Extension, find_packages, setup
from setuptools.command.build_ext import build_ext

package_name = 'dynamic_predictor'
HERE = os.path.dirname(os.path.abspath(__file__))


class BuildKernel(build_ext):
    """Build the kernel extension with CMake (``scripts/build_kernel.sh``), not distutils.

    In place or editable (``develop``, ``pip install -e``) it shares the build directory of
    ``make kernel`` (``build/kernel``), so CMake rebuilds only what changed.
    """

    def build_extension(self, ext):
        target = os.path.abspath(self.get_ext_fullpath(ext.name))
        if self.inplace or getattr(self, 'editable_mode', False):
            build_dir = os.path.join(HERE, 'build', 'kernel')
        else:
            build_dir = os.path.join(os.path.abspath(self.build_temp), 'kernel')
        subprocess.check_call(['bash', os.path.join(HERE, 'scripts', 'build_kernel.sh'),
                               sys.executable, build_dir, os.path.dirname(target)])
        if not os.path.exists(target):
            raise RuntimeError(f'the kernel build did not produce {target}')


setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(include=[package_name, package_name + '.*']),
    ext_modules=[Extension(package_name + '.model._kernel', sources=[])],
    cmdclass={'build_ext': BuildKernel},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
        ('share/' + package_name + '/config/robots', glob('config/robots/*')),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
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
            'dynamic_predictor_managed_node = dynamic_predictor.ros.node:main_managed',
            'dynamic-predictor = dynamic_predictor.cli:main',
        ],
    },
)
