"""ament_python package ieds_plant; also installs with ``pip install -e``."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "ieds_plant"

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
        "ROS-free 7-DOF electromechanical IEDS plant core (IPMSM, current loop, gear mesh"
        "es, shafts, road load) and its rclpy node."
    ),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            'plant_node = ieds_plant.plant_node:main',
        ],
    },
)
