"""Production-line runs: every unit through the pipeline on Dask, the SQLite store, the fleet view.

:func:`tofcal.batch.run.run_batch` (``tofcal batch``), :mod:`tofcal.batch.store`
(``RUN/fleet.sqlite``), :func:`tofcal.batch.fleet.fleet_view` (``tofcal fleet``); docs/batch.md.
"""
