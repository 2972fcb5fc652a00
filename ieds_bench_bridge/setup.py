"""ament_python package ieds_bench_bridge; also installs with ``pip install -e``."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "ieds_bench_bridge"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={PACKAGE: ["config/*.yaml", "config/*.dbc"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
        ("share/" + PACKAGE + "/config", glob(PACKAGE + "/config/*")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="IEDS HIL developers",
    maintainer_email="ieds-hil@example.org",
    description=(
        "DBC/CAN codec, bus, bench profile, bridge core, bench emulator and the bridge rclpy "
        "node."
    ),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            'bridge_node = ieds_bench_bridge.bridge_node:main',
        ],
    },
)
