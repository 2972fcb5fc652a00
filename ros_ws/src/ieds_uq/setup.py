"""ament_python package ieds_uq; also installs with ``pip install -e``."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "ieds_uq"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={PACKAGE: ["config/*.yaml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
        ("share/" + PACKAGE + "/config", glob(PACKAGE + "/config/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="IEDS HIL developers",
    maintainer_email="ieds-hil@example.org",
    description="Uncertainty quantification and parameter sweeps of the IEDS model on Dask.",
    license="Apache-2.0",
)
