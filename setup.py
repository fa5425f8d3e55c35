from glob import glob

from setuptools import find_packages, setup

package_name = "energy_safety_controller"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
        ("share/" + package_name + "/config/body_regions", glob("config/body_regions/*.yaml")),
        ("share/" + package_name + "/urdf", glob("urdf/*.urdf")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="energy_safety_controller developers",
    maintainer_email="dev@energy-safety.example",
    description="Kinetic-energy safety QP controller for robots sharing their workspace with humans",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "paper_experiments = energy_safety_controller.experiments:main",
            "controller_node = energy_safety_controller.ros.controller_node:main",
            "sim_node = energy_safety_controller.ros.sim_node:main",
            "control_node = energy_safety_controller.ros.control_node:main",
            "obstacle_node = energy_safety_controller.ros.obstacle_node:main",
            "human_node = energy_safety_controller.ros.human_node:main",
            "human_experiment = energy_safety_controller.human_experiment:main",
            "contact_experiment = energy_safety_controller.contact_experiment:main",
            "bag_recorder = energy_safety_controller.ros.bag_recorder:main",
            "plot_bag = energy_safety_controller.plot_bag:main",
            "bringup = energy_safety_controller.ros.bringup:main",
            "ros2lite = energy_safety_controller.ros.cli:main",
        ],
    },
)
