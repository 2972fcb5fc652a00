"""ament_python package ieds_bringup: launch files and the launch profiles they follow."""
from glob import glob

from setuptools import setup

PACKAGE = "ieds_bringup"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=[PACKAGE],
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
        ("share/" + PACKAGE + "/launch", glob("launch/*.launch.py")),
        ("share/" + PACKAGE + "/config", glob("config/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="IEDS HIL developers",
    maintainer_email="ieds-hil@example.org",
    description="Launch files of the IEDS HIL suite for full ROS 2 installs.",
    license="Apache-2.0",
)
