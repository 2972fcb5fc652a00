"""ament_python package ieds_controller; also installs with ``pip install -e``."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "ieds_controller"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={PACKAGE: ["config/*.yaml", "config/*.dbc", "config/*/*.yaml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
        ("share/" + PACKAGE + "/config", [f for f in glob(PACKAGE + "/config/*")
                                          if not f.endswith("/scenarios")
                                          and not f.endswith("/profiles")]),
        ("share/" + PACKAGE + "/config/scenarios", glob(PACKAGE + "/config/scenarios/*")),
        ("share/" + PACKAGE + "/config/profiles", glob(PACKAGE + "/config/profiles/*")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="IEDS HIL developers",
    maintainer_email="ieds-hil@example.org",
    description=(
        "ROS-free PD pole-placement + 5th/7th harmonic current injection (PD-HCI) control"
        "ler core, metrics and its rclpy node."
    ),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            'controller_node = ieds_controller.controller_node:main',
        ],
    },
)
