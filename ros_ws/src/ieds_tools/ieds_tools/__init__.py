"""ieds_tools: the ``ieds`` command line, launcher, recorder, bags, replay and benchmarks.

The one package that imports all the others (ieds_common <- ieds_plant <- ieds_controller <-
ieds_bench_bridge <- ieds_tools).
"""

__version__ = "0.1.0"
