"""ament_python package ieds_uq: metadata in setup.cfg, colcon's data files here."""
from glob import glob

from setuptools import setup

P = "ieds_uq"
setup(data_files=[("share/ament_index/resource_index/packages", ["resource/" + P]),
                  ("share/" + P, ["package.xml"]),
                  (f"share/{P}/config", glob(f"{P}/config/*.yaml"))])
