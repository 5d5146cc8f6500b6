"""ament_python package super4dr_ros: installable with pip (venv) and with colcon."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "super4dr_ros"
EXECUTABLES = ["odom_node", "map_optimizer_node"]

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=["super4dr_ros*", "super4dr_core*", "msg_adapters*"]),
    package_data={"super4dr_ros": ["resources/*"], "super4dr_core.odometry": ["models/*.pt", "models/*.yaml", "models/*.md"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*")),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
        (f"share/{PACKAGE}/rviz", glob("rviz/*.rviz")),
        # `ros2 run super4dr_ros <exe>` looks in <prefix>/lib/<pkg>; pip puts console scripts in <prefix>/bin.
        (f"lib/{PACKAGE}", [f"scripts/{name}" for name in EXECUTABLES]),
    ],
    install_requires=["numpy", "scipy", "numba", "rosbags", "pyyaml", "tqdm"],
    zip_safe=True,
    maintainer="Super4DR developers",
    maintainer_email="dev@super4dr.invalid",
    description="4D radar odometry and gaussian-based map optimization (Super4DR) for ROS 2 Jazzy.",
    license="Apache-2.0",
    python_requires=">=3.10",
    entry_points={
        "console_scripts": [
            "odom_node = super4dr_ros.odom_node:main",
            "map_optimizer_node = super4dr_ros.map_optimizer_node:main",
            "super4dr = super4dr_ros.cli:main",
        ],
    },
)
