"""ament_python package ieds_bench_bridge: metadata in setup.cfg, colcon's data files here, and
the compiled CAN path (src/canio: C++17, pybind11, zlib) as the extension
``ieds_bench_bridge.can._canio``. Without a C++ compiler the package still installs; the bridge
then runs the Python path and says so (docs/can.md, "The compiled CAN path")."""
import os
from glob import glob

from setuptools import setup

P = "ieds_bench_bridge"
CONFIG_DIRS = ('config',)  # installed to share/ieds_bench_bridge/<dir>

ext_modules = []
if os.environ.get("IEDS_NO_NATIVE", "") != "1":
    from pybind11.setup_helpers import Pybind11Extension

    ext_modules.append(Pybind11Extension(
        f"{P}.can._canio", sorted(glob("src/canio/*.cpp")), include_dirs=["src/canio"],
        libraries=["z"], cxx_std=17, extra_compile_args=["-O2", "-Wall"],
        extra_link_args=["-pthread"]))

setup(data_files=[("share/ament_index/resource_index/packages", ["resource/" + P]),
                  ("share/" + P, ["package.xml"]),
                  *[(f"share/{P}/{d}", glob(f"{P}/{d}/*.*")) for d in CONFIG_DIRS]],
      ext_modules=ext_modules)
