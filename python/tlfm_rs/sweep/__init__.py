"""Robustness sweeps: a grid of scenarios as data, run on Dask, stored as Parquet.

A :class:`Grid` lists values per *axis*; its :meth:`Grid.jobs` is the Cartesian product, one
:class:`SweepJob` per combination.  Every job is plain data (controller name and factory
options, the scenario keywords of :func:`tlfm_rs.scenario.run_scenario`, the payload the shared
model is identified at) plus the package version and the controller's preset and defaults
(:func:`controller_defaults`), and its key is a stable hash of all of it: the same job has the
same key in every process, on every machine, in every re-run; a new package version, other
controller options, another preset or a changed default give new keys.

:func:`run_sweep` runs the jobs that are not yet in the output directory (see
:mod:`tlfm_rs.engine`: a LocalCluster with one worker process per core by default, or any Dask
cluster by address), writes one Parquet row per job as it finishes, and compacts the rows into
``results.parquet`` at the end.  A killed sweep keeps every finished row; running the same grid
again runs only the missing jobs.  :func:`write_summary` draws the robustness maps, box plots
and the ranking table (``summary.md``).

Axes
----
``controllers``
    Registered controller names.
``payload``, ``model_payload``, ``noise``, ``td``, ``duration``
    Numbers: the plant's payload at the start (kg, 0-10), the payload the shared model is
    identified at and the controllers are told (kg; ``None`` = the job's ``payload``; a
    different value is a model mismatch), the standard deviation of the tip-angle measurement
    noise (rad), the move time of the reference (s) and the run length (s).
``sensors``
    ``"white"`` (white Gaussian noise of ``noise`` rad std on both tip angles) or
    ``"quantized"`` (the same, then rounded to the 2^14-count encoder step ``2π/2^14`` rad of
    :meth:`tlfm_rs.Sensors.realistic`; with ``noise = 5e-5`` it is that preset).  The
    identification experiment of the job's model measures through the same sensors.
``payload_switch``
    ``None`` or ``(t_s, kg)``: an unannounced payload change.
``target``
    ``(rad, rad)`` final tip angles.
``seeds``
    Non-negative integers: the noise seed and the seed of the identification experiment.

Each axis is a list, or a string: ``"a,b,c"`` or the range ``"start:stop:num"`` (``num``
evenly spaced values from ``start`` to ``stop`` inclusive).  Pair axes take ``"x:y"`` entries,
``"a:b,c:d"``; ``payload_switch`` and ``model_payload`` also take ``none``.
"""

from __future__ import annotations

from tlfm_rs.sweep.grid import (
    AXES,
    SENSOR_MODELS,
    Grid,
    SweepJob,
    controller_defaults,
    job_spec,
    parse_axis,
    sensors_of,
)
from tlfm_rs.sweep.run import metric_names, run_job, run_sweep
from tlfm_rs.sweep.store import TIMING_COLUMNS, load_results, stored_keys
from tlfm_rs.sweep.summary import (
    AXIS_COLUMNS,
    AXIS_LABELS,
    DEFAULT_METRIC,
    boxplots,
    heatmaps,
    ranking,
    write_summary,
)

__all__ = [
    "AXES",
    "AXIS_COLUMNS",
    "AXIS_LABELS",
    "DEFAULT_METRIC",
    "SENSOR_MODELS",
    "TIMING_COLUMNS",
    "Grid",
    "SweepJob",
    "boxplots",
    "controller_defaults",
    "heatmaps",
    "job_spec",
    "load_results",
    "metric_names",
    "parse_axis",
    "ranking",
    "run_job",
    "run_sweep",
    "sensors_of",
    "stored_keys",
    "write_summary",
]
