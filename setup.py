"""Install coadapt_ros with colcon (ament_python) or pip."""

from glob import glob
import os

from setuptools import find_packages, setup

PACKAGE = 'coadapt_ros'


def tree(folder):
    """List (install dir, files) pairs that install ``folder`` under share/coadapt_ros."""
    pairs = []
    for root, _, files in os.walk(folder):
        paths = [os.path.join(root, f) for f in sorted(files)]
        if paths:
            pairs.append((os.path.join('share', PACKAGE, root), paths))
    return pairs


setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/urdf', glob('urdf/*.urdf')),
    ] + tree('config') + tree('data'),
    install_requires=['setuptools'],
    # colcon test runs pytest (not unittest) only for packages that declare a pytest test
    # dependency; as Jazzy's `ros2 pkg create` template: the 'test' extra (setuptools >= 72
    # ignores tests_require, which colcon reads too)
    extras_require={'test': ['pytest']},
    zip_safe=True,
    maintainer='coadapt_ros maintainers',
    maintainer_email='maintainers@coadapt-ros.invalid',
    description='Co-active learning to adapt humanoid movement for manipulation (ROS 2).',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'coadapt-demo = coadapt_ros.apps.demo:main',
            'coadapt-generate-demos = coadapt_ros.synthetic.demo_generator:main',
            'coadapt-experiments = coadapt_ros.apps.experiments:main',
            'coadapt-bag-reindex = coadapt_ros.apps.bag_reindex:main',
            'sim_node = coadapt_ros.nodes.sim_node:main',
            'imitation_node = coadapt_ros.nodes.imitation_node:main',
            'adaptation_node = coadapt_ros.nodes.adaptation_node:main',
            'feedback_node = coadapt_ros.nodes.feedback_node:main',
            'learning_node = coadapt_ros.nodes.learning_node:main',
            'bag_recorder = coadapt_ros.nodes.bag_recorder:main',
        ],
    },
)
