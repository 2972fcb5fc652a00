"""ament_python package ieds_tools: metadata in setup.cfg, colcon's data files here."""
from glob import glob

from setuptools import setup

P = "ieds_tools"
# installed to share/ieds_tools/<dir>
CONFIG_DIRS = ('config', 'config/profiles', 'config/campaigns', 'config/foxglove')
setup(data_files=[("share/ament_index/resource_index/packages", ["resource/" + P]),
                  ("share/" + P, ["package.xml"]),
                  *[(f"share/{P}/{d}", glob(f"{P}/{d}/*.*")) for d in CONFIG_DIRS]])
