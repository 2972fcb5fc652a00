"""ament_python package ieds_common; also installs with ``pip install -e``."""
from setuptools import find_packages, setup

PACKAGE = "ieds_common"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="IEDS HIL developers",
    maintainer_email="ieds-hil@example.org",
    description=(
        "Base of the IEDS HIL suite: the ROS interface contract, CDR layouts, QoS, parameter"
        "-file checks, the lockstep protocol, run statistics and the rclpy node plumbing."
    ),
    license="Apache-2.0",
)
