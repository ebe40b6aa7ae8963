"""Batch mode on a Dask cluster (``dask.distributed``): ``kneejax estimate DIR --out-dir OUT --scheduler ADDRESS``.

Needs the optional extra ``kneejax[dask]`` (``dask`` and ``distributed``); nothing else in
kneejax imports this module, so the local batch needs no Dask.

The same outputs, records and skip/resume rules as the local batch
(:func:`kneejax.batch_mode.estimate_files`), with the work on the cluster's workers:

* this process decides what is up to date (:func:`kneejax.batch_mode.up_to_date`) and submits the
  rest in chunks of recordings, one task each (``client.submit``);
* a worker runs the local batch on its chunk (reading, calibration, length buckets, its own
  devices) without writing, and returns the files' texts;
* this process writes each recording's CSV and run record, atomically, as its task completes
  (``as_completed``), so a run that is stopped keeps every output written so far and a rerun
  does only the rest.

The workers read the inputs by the paths given (a shared file system, or the same paths on each
worker), need kneejax installed, and use their own compilation cache
(:mod:`kneejax.cache`; ``KNEEJAX_NO_CACHE`` in the workers' environment, or ``no_cache=True``,
switches it off there). A recording's calibration and angles do not depend on which
other recordings share its calls (calls of a fixed size per length bucket,
:func:`kneejax.batch_mode.estimate_files`), so the CSVs are byte for byte those of the local batch
(tests/test_distributed.py).
"""

from __future__ import annotations

import os
from collections.abc import Iterator

import jax
import numpy as np
from dask.distributed import Client, as_completed

from . import cache
from .batch_mode import COHORT_TABLE, FileOutcome, batch_outputs, estimate_files, plan_batch
from .cohort import cohort_writer
from .files import session_files
from .outputs import EstimateOptions, OutputError, check_outputs, write_files

#: recordings per task: enough to share a vmapped call and the reading ahead, few enough that
#: the cluster's workers all get work and a lost worker costs little
CHUNK = 4


def _run_chunk(jobs, options: EstimateOptions, calibration, inputs, no_cache: bool) -> list[FileOutcome]:
    """On a worker: the local batch on ``jobs`` without writing (the texts come back)."""
    if no_cache:
        cache.disable()
    else:
        cache.ensure()
    return list(estimate_files(jobs, options, calibration, inputs, write=False))


def estimate_files_dask(client: Client | str, jobs, options: EstimateOptions, calibration=None, inputs=(),
                        chunk: int = CHUNK, no_cache: bool = False) -> Iterator[FileOutcome]:
    """:func:`kneejax.batch_mode.estimate_files` on a Dask cluster; yields each recording's
    :class:`~kneejax.batch_mode.FileOutcome` once its files are written here.

    ``client``: a ``dask.distributed.Client``, or a scheduler address (``tcp://HOST:PORT``) to
    connect to for this run. ``chunk``: recordings per task. ``no_cache``: the workers compile
    without kneejax's compilation cache.
    """
    own = isinstance(client, str)
    if own:
        client = Client(client)
    jobs = list(jobs)
    if calibration is not None:  # plain host arrays travel; JAX arrays are rebuilt on the worker
        calibration = jax.tree_util.tree_map(np.asarray, calibration)
    try:
        futures = {}
        for start in range(0, len(jobs), max(1, chunk)):
            part = jobs[start:start + max(1, chunk)]
            future = client.submit(_run_chunk, part, options, calibration, list(inputs), no_cache, pure=False)
            futures[future] = start
        for future in as_completed(futures):
            start = futures[future]
            try:
                outcomes = future.result()
            except Exception as e:  # a lost worker or a task that could not run: its files fail
                for i, (path, out) in enumerate(jobs[start:start + max(1, chunk)]):
                    yield FileOutcome.failure(start + i, path, out, f"{path}: task failed: {type(e).__name__}: {e}")
                continue
            for o in outcomes:
                o = o._replace(index=start + o.index)
                if o.status == "ok":
                    try:
                        write_files(o.files)
                    except OutputError as e:
                        o = o._replace(status="FAILED", detail=str(e), lines=[])
                yield o._replace(files=[])
    finally:
        if own:
            client.close()


def estimate_folder(sessions, out_dir: str, client: Client | str, options: EstimateOptions | None = None,
                    force: bool = False, calibration=None, chunk: int = CHUNK, no_cache: bool = False,
                    table: str | None = None) -> list[tuple[str, str, str]]:
    """Batch mode from Python on a Dask cluster: every session file in ``sessions`` (files or
    folders of ``*.npz``) into ``out_dir/NAME.csv`` and its record ``NAME.csv.json``, and the
    cohort table (a row per session, :mod:`kneejax.cohort`) into ``table`` (``.csv`` or
    ``.parquet``; default ``out_dir/cohort.csv``), as ``kneejax estimate FOLDER --out-dir`` does.

    Outputs that are up to date (newer than the input, made with the same options) are skipped
    unless ``force``. ``options``: as for :func:`kneejax.outputs.estimate_file` (records compare
    them, so a run from the command line and one from here share outputs when the options are the
    same). Returns ``(path, status, detail)`` per session, in
    the order of the inputs: ``"ok"``, ``"skipped"`` or ``"FAILED"``.
    """
    options = EstimateOptions() if options is None else options
    files = session_files(list(sessions) if not isinstance(sessions, str) else [sessions])
    outs = batch_outputs(files, out_dir)
    deps = [p for p in (options.calibration, options.params) if p]
    table = os.path.join(out_dir, COHORT_TABLE) if table is None else table
    write_table = cohort_writer(table)  # a bad extension or a missing extra: before any work
    check_outputs([table], [*files, *outs, *deps])
    rows, cohort, jobs, todo = plan_batch(files, outs, deps, options, force, redo="force")
    for o in estimate_files_dask(client, jobs, options, calibration, files, chunk, no_cache):
        rows[todo[o.index]] = (o.path, o.status, o.detail)
        cohort[todo[o.index]] = o.row
    write_files([(table, write_table([r for r in cohort if r is not None]))])
    return rows
