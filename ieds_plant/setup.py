"""ament_python package ieds_plant: metadata in setup.cfg, colcon's data files here."""
from glob import glob

from setuptools import setup

P = "ieds_plant"
CONFIG_DIRS = ('config',)  # installed to share/ieds_plant/<dir>
setup(data_files=[("share/ament_index/resource_index/packages", ["resource/" + P]),
                  ("share/" + P, ["package.xml"]),
                  *[(f"share/{P}/{d}", glob(f"{P}/{d}/*.*")) for d in CONFIG_DIRS]])
