"""ament_python package ieds_tools; also installs with ``pip install -e``."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "ieds_tools"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={PACKAGE: ["config/*.yaml", "config/*/*.yaml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
        ("share/" + PACKAGE + "/config", [f for f in glob(PACKAGE + "/config/*")
                                          if not f.endswith("/profiles")]),
        ("share/" + PACKAGE + "/config/profiles", glob(PACKAGE + "/config/profiles/*")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="IEDS HIL developers",
    maintainer_email="ieds-hil@example.org",
    description=(
        "Tools of the IEDS HIL suite: the ieds command line, the launcher, the recorder node, "
        "bags (writer, reader, recovery, signals, comparison), replay and the benchmarks."
    ),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            'ieds = ieds_tools.cli:main',
            'recorder_node = ieds_tools.recorder_node:main',
        ],
    },
)
