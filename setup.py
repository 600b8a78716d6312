from glob import glob

from setuptools import find_packages, setup

package_name = 'sparse_enhance'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['weights/*.pt', 'config/*.yaml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml') + glob('config/*.xml')),
        ('share/' + package_name + '/config/train', glob('config/train/*.yaml')),
    ],
    # Versions are pinned once, in requirements.txt (installed by scripts/setup_venv.sh).
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='sparse_enhance developers',
    maintainer_email='dev@sparse-enhance.invalid',
    description='Video enhancement from sparse LiDAR depth and IMU ego-motion (ROS 2 Jazzy).',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'sparse-enhance = sparse_enhance.tools.cli:main',
            'enhance_node = sparse_enhance.ros.node:main',
        ],
    },
)
