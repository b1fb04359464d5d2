"""ament_python package definition (built by colcon, installable by pip)."""

from glob import glob

from setuptools import find_packages, setup

package_name = "fear_ros"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(include=["fear_ros", "fear_ros.*", "msg_adapters", "msg_adapters.*"]),
    package_data={package_name: ["fastdds_discovery.xml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", sorted(glob("config/*.yaml"))),
        ("share/" + package_name + "/launch", sorted(glob("launch/*.launch.py"))),
    ],
    # Runtime dependencies are pinned in requirements.txt (and named in package.xml for rosdep);
    # listing them here would let `pip install .` pull an unpinned torch with its CUDA wheels.
    install_requires=["setuptools"],
    python_requires=">=3.10",
    zip_safe=True,
    maintainer="fear_ros maintainers",
    maintainer_email="maintainers@fear-ros.invalid",
    description="Intrinsic Fear as a ROS 2 safety layer for reinforcement learning.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "env_node = fear_ros.nodes.env_node:main",
            "fear_node = fear_ros.nodes.fear_node:main",
            "agent_node = fear_ros.nodes.agent_node:main",
            "recorder_node = fear_ros.nodes.recorder_node:main",
            "bag_env_node = fear_ros.nodes.bag_env_node:main",
            "robot_sim_node = fear_ros.nodes.robot_sim_node:main",
            "wander_node = fear_ros.nodes.wander_node:main",
            "shield_node = fear_ros.nodes.shield_node:main",
            "fear-ros = fear_ros.cli:main",
        ],
    },
)
