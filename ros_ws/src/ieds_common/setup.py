"""ament_python package ieds_common: metadata in setup.cfg, colcon's data files here."""
from setuptools import setup

P = "ieds_common"
setup(data_files=[("share/ament_index/resource_index/packages", ["resource/" + P]),
                  ("share/" + P, ["package.xml"])])
