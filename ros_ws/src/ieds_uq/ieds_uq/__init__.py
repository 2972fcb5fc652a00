"""Uncertainty quantification and parameter sweeps of the IEDS model.

A YAML spec (:mod:`.spec`) names the uncertain parameters by the parameter files' dotted keys;
:mod:`.samplers` draws the sample table, :mod:`.evaluate` turns one sample into outputs (no ROS),
:mod:`.engine` runs batches of samples on Dask distributed, :mod:`.store` appends them to Parquet
as they complete, :mod:`.report` writes ``report.md`` and the plots. ``ieds sweep`` is
:mod:`.command`.
"""
