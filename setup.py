"""Build script: works both as an ament_python package (colcon build) and with pip install ."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "camcal_ros"

setup(
    name=PACKAGE,
    version="0.1.0",
    description="On-robot camera calibration for ROS 2: intrinsics, distortion and extrinsics",
    long_description=open("README.md", encoding="utf-8").read(),
    long_description_content_type="text/markdown",
    license="Apache-2.0",
    python_requires=">=3.10",
    packages=find_packages(include=[PACKAGE, f"{PACKAGE}.*"]),
    package_data={PACKAGE: ["bag/msg_definitions/*/msg/*.msg"]},
    include_package_data=True,
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
    ],
    # rclpy and the message packages come from ROS (apt, or the ros-* wheels
    # installed by scripts/camcal-setup); the core and the offline CLI need only these.
    install_requires=[
        "numpy>=1.26",
        "scipy>=1.11",
        "opencv-python-headless>=4.6",
        "PyYAML>=5.4",
        "mcap>=1.1",
        "mcap-ros2-support>=0.5",
    ],
    extras_require={"test": ["pytest>=7", "hypothesis>=6"], "fleet": ["dask[distributed]>=2024.1", "fsspec>=2023.1", "pyarrow>=14"]},
    zip_safe=True,
    entry_points={
        "console_scripts": [
            "camcal = camcal_ros.cli:main",
            "camcal_node = camcal_ros.ros.node:main",
        ],
    },
)
