"""Batch mode: many recordings into their outputs (``kneejax estimate FILES... --out-dir DIR``).

What each recording gets is what :func:`kneejax.outputs.estimate_file` writes with a run record
(the same checks, warnings, summary and bytes); this module decides which recordings to do
(:func:`batch_outputs`, :func:`up_to_date`) and shares the work between them
(:func:`estimate_files`): a reader thread ahead of the computation, and recordings of similar
lengths padded to one length and estimated in one vmapped call (:mod:`kneejax.batching`).
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import NamedTuple

import jax

from .api import hinge_test, hinge_test_params, judge
from .batching import (
    BUCKET_BASE,
    BUCKET_FACTOR,
    PIECE,
    bucket_length,
    estimate_padded,
    group_size,
    padded_fields,
    recording_sharding,
)
from .calibration import Calibration, calibrate_many, undetermined, unstack
from .cohort import cohort_row, row_of_record
from .corrections import name_of
from .outputs import (
    EstimateOptions,
    OutputError,
    check_outputs,
    default_estimate,
    file_calibration,
    file_method,
    finish_file,
    load_file,
    method_for,
    named_correction,
    record_path,
    recording_knee,
    refine,
    run_record,
    write_files,
)
from .params import Params
from .readers import EXTENSIONS
from .session import Session, SessionError
from .windows import WindowReport

#: recordings per vmapped calibration call in batch mode, on an accelerator. On a CPU a vmapped
#: call runs every row's solver loops as long as the slowest row's and compiles one program per
#: call size, so batch mode calibrates one recording at a time there (docs/performance.md)
ACCELERATOR_CALIBRATION_GROUP = 8
#: the cohort table batch mode writes into its output folder unless told otherwise (``--table``)
COHORT_TABLE = "cohort.csv"


def calibration_group() -> int:
    """Recordings per calibration call in batch mode: 1 on a CPU, else :data:`ACCELERATOR_CALIBRATION_GROUP`."""
    return 1 if jax.default_backend() == "cpu" else ACCELERATOR_CALIBRATION_GROUP


# --------------------------------------------------------------------------- what to do
def left_out(paths) -> list[str]:
    """Recordings in the folders among ``paths`` that batch mode leaves out (not ``*.npz``)."""
    other = tuple(e for fmt, ext in EXTENSIONS.items() if fmt != "npz" for e in ext)
    return [os.path.join(p, f) for p in paths if os.path.isdir(p) for f in sorted(os.listdir(p)) if f.lower().endswith(other)]


def batch_outputs(files, out_dir: str, extension: str = ".csv") -> list[str]:
    """Batch mode's ``out_dir/NAME.EXT`` per session (``extension``, with its dot, picks the format:
    :mod:`kneejax.formats`); :class:`~kneejax.outputs.OutputError` (before any computation) when
    two different sessions would write the same output (the same name in two folders)."""
    outs, first = [], {}
    for path in files:
        out = os.path.join(out_dir, os.path.splitext(os.path.basename(path))[0] + extension)
        other = first.setdefault(out, path)
        if os.path.realpath(other) != os.path.realpath(path):
            raise OutputError(f"{other} and {path} would both write {out}; run them into different --out-dir folders")
        outs.append(out)
    return outs


def read_record(out: str) -> dict:
    """The run record of the angles file ``out`` (:func:`kneejax.outputs.record_path`, JSON)."""
    with open(record_path(out)) as f:
        return json.load(f)


class BatchPlan(NamedTuple):
    """What a batch run does (:func:`plan_batch`), per input in order: its summary row
    ``(path, status, detail)`` and cohort row where it is skipped (else ``None``, filled in as its
    job finishes), and the jobs ``(path, out)`` to run with each one's input index (``todo``)."""

    rows: list
    cohort: list
    jobs: list[tuple[str, str]]
    todo: list[int]


def plan_batch(files, outs, deps, options: EstimateOptions, force: bool, redo: str = "--force") -> BatchPlan:
    """Which of ``files`` (into ``outs``) to estimate: the ones not :func:`up_to_date` (all with
    ``force``); a skipped one's cohort row comes from its run record (``redo``: how the message
    says to redo it)."""
    rows: list = [None] * len(files)
    cohort: list = [None] * len(files)
    jobs, todo = [], []
    for k, (path, out) in enumerate(zip(files, outs, strict=True)):
        if not force and up_to_date(path, out, deps, options):
            rows[k] = (path, "skipped", f"output up to date ({redo} to redo)")
            cohort[k] = row_of_record(read_record(out), path)
        else:
            jobs.append((path, out))
            todo.append(k)
    return BatchPlan(rows, cohort, jobs, todo)


def up_to_date(path: str, out: str, deps, options: EstimateOptions) -> bool:
    """``out`` is newer than ``path`` and ``deps`` and was made with the same options (its
    :func:`~kneejax.outputs.run_record`, ``NAME.csv.json``, is this run's)."""
    newest_input = max([os.path.getmtime(p) for p in [path, *deps] if os.path.exists(p)], default=0.0)
    if not (os.path.exists(out) and os.path.getmtime(out) >= newest_input):
        return False
    try:
        recorded = read_record(out)
        recorded.pop("recording", None)  # what the recording decided (its knee): follows from the input
        if not isinstance(recorded.pop("cohort", None), dict):  # a record without its cohort row: redo
            return False
        return recorded == run_record(path, options)
    except (OSError, ValueError):  # no record (an older run), or unreadable: redo
        return False


# --------------------------------------------------------------------------- one recording's way through a batch
class FileOutcome(NamedTuple):
    """What batch mode reports for one recording: ``status`` ``"ok"`` (its files written, or in
    ``files`` where the caller writes them) or ``"FAILED"`` (``detail``: the one-line error), and
    its row of the cohort table (:func:`kneejax.cohort.cohort_row`: its figures, or its error)."""

    index: int
    path: str
    out: str
    status: str
    lines: list
    problems: list
    detail: str
    files: list
    row: dict

    @classmethod
    def failure(cls, index: int, path: str, out: str, message: str) -> FileOutcome:
        """A recording that failed with ``message`` (its cohort row says so)."""
        return cls(index, path, out, "FAILED", [], [], message, [], cohort_row(path, error=message))


class Job(NamedTuple):
    """One recording of a batch: its place among the jobs, its input and its output CSV."""

    index: int
    path: str
    out: str

    def failed(self, error: Exception, expected: tuple[type[Exception], ...] = (SessionError, ValueError)) -> FileOutcome:
        """The outcome of this job failing with ``error``: one of the ``expected`` errors (a bad
        input) by its own message, any other (a bug or an input nobody foresaw) as unexpected,
        with the input's path."""
        message = str(error) if isinstance(error, expected) else f"{self.path}: unexpected {type(error).__name__}: {error}"
        return FileOutcome.failure(self.index, self.path, self.out, message)


class Read(NamedTuple):
    """A job read, validated and oriented (:func:`kneejax.outputs.load_file`), with the warnings so far."""

    job: Job
    session: Session
    windows: WindowReport | None
    problems: list[str]


class Calibrated(NamedTuple):
    """A job ready to estimate: its calibration and its ``params`` (with the correction chosen for it)."""

    job: Job
    session: Session
    windows: WindowReport | None
    calibration: Calibration
    problems: list[str]
    params: Params


class Batch(NamedTuple):
    """What every job of one :func:`estimate_files` call shares."""

    options: EstimateOptions
    calibration: Calibration | None  # from another recording, or None: each recording's own
    choose: Callable  # calibration -> (params, correction name): :func:`kneejax.outputs.method_for` of the options
    write: bool
    n_devices: int


def _read(job: Job, options: EstimateOptions, inputs) -> Read:
    """The reader thread's part of a job: output checks, read, windows, orientations."""
    check_outputs([job.out], [job.path, *inputs, *options.inputs])
    session, windows = load_file(job.path, options)
    return Read(job, session, windows, list(session.problems))


def _finish(batch: Batch, member: Calibrated, result, agreement=None) -> FileOutcome:
    """One estimated job's checks, summary and files (:func:`kneejax.outputs.finish_file`), written
    here where ``batch.write`` (``agreement``: the paper's updates', where they were judged)."""
    job = member.job
    try:
        done = finish_file(job.path, job.out, batch.options, member.session, member.windows,
                           member.calibration, result, member.params, member.problems, agreement)
        lines, problems, files = done.lines, done.problems, done.files
        if batch.write:
            write_files(files)
            files = []
        return FileOutcome(job.index, job.path, job.out, "ok", lines, problems, "; ".join(problems) if problems else f"-> {job.out}", files,
                           cohort_row(job.path, done))
    except Exception as e:  # a bug or an input nobody foresaw: this file fails, the others go on
        return job.failed(e)


# --------------------------------------------------------------------------- calibration
def _batched_calibrations(batch: Batch, members: list[Read]) -> dict[int, Calibration]:
    """Member index -> its paper calibration from a vmapped call, where :func:`calibration_group` > 1
    (an accelerator) and the member has a flexion-only ``hinge_cal``; empty otherwise.

    The calls have always :func:`calibration_group` rows, padded with copies: a vmapped call's rows
    do not depend on one another but its rounding depends on its batch size, so a recording's
    calibration, hence its CSV, is the same whichever recordings share its call (a rerun of part
    of a batch, a Dask chunk). A call that fails leaves its members out (one by one instead), so
    that only the bad recording fails.
    """
    size = calibration_group()
    paper = [i for i, m in enumerate(members) if m.session.hinge_cal is not None]
    if batch.calibration is not None or size <= 1 or not paper or batch.options.calibration_method == "movement":
        return {}
    cals = {}
    for start in range(0, len(paper), size):
        chunk = paper[start:start + size]
        try:
            sessions = [members[i].session for i in chunk]
            rows = unstack(calibrate_many(sessions + [sessions[-1]] * (size - len(sessions))))[:len(sessions)]
            # a window that leaves the axes undetermined: one by one, where calibrate takes the movement
            cals.update((i, c) for i, s, c in zip(chunk, sessions, rows)
                        if not undetermined(c, s.thigh_gyr[s.window("hinge_cal")], s.shank_gyr[s.window("hinge_cal")]))
        except Exception:  # noqa: BLE001 - one recording the batched call cannot take: one by one
            pass
    return cals


def _calibrated(batch: Batch, members: list[Read]) -> tuple[list[Calibrated], list[FileOutcome]]:
    """The members that calibrate (each with its calibration's
    :meth:`~kneejax.Calibration.warnings` and its correction, :func:`~kneejax.outputs.method_for`),
    and the outcomes of those that fail. Those without a batched calibration
    (:func:`_batched_calibrations`; all of them on a CPU) calibrate one by one, as a single file
    does (the same program, the same bytes)."""
    cals = _batched_calibrations(batch, members)
    good, bad = [], []
    for i, m in enumerate(members):
        try:
            cal = cals[i] if i in cals else file_calibration(m.session, batch.calibration, batch.options)
            problems = m.problems + cal.warnings()
            params, _, cal = file_method(batch.options, cal, recording_knee(batch.options.knee, m.session), batch.choose)
            cal, _ = refine(m.session, cal, params, batch.options)
            good.append(Calibrated(m.job, m.session, m.windows, cal, problems, params))
        except Exception as e:  # a bug or an input nobody foresaw: this file fails, the others go on
            bad.append(m.job.failed(e))
    return good, bad


# --------------------------------------------------------------------------- estimation
def _estimate_bucket(batch: Batch, members: list[Read], length: int) -> Iterator[FileOutcome]:
    """Recordings padded to one ``length``: calibrated, then one vmapped call per correction
    (:func:`kneejax.batching.estimate_padded`, over all devices)."""
    good, bad = _calibrated(batch, members)
    yield from bad
    by_correction: dict[str, list[Calibrated]] = {}  # one program and one Params per correction
    for m in good:
        by_correction.setdefault(name_of(m.params.correction), []).append(m)
    for group in by_correction.values():
        try:
            rows = [padded_fields(m.session, length) for m in group]
            results = estimate_padded(rows, [m.calibration for m in group], group[0].params,
                                      group_size(length, batch.n_devices), [m.session.n for m in group])
        except Exception as e:  # the whole call failed: each of its files fails, the batch goes on
            yield from (m.job.failed(e, expected=()) for m in group)
            continue
        yield from _judged(batch, group, results, length)


def _judged(batch: Batch, group: list[Calibrated], results, length: int) -> Iterator[FileOutcome]:
    """The outcomes of one vmapped call's members, where their correction is unnamed judged as
    :func:`kneejax.api.estimate_default` does (:func:`kneejax.api.judge`): those whose updates do
    not agree as a hinge's are estimated again, together, with
    :data:`~kneejax.api.NOT_A_HINGE_CORRECTION`. A named correction is kept, its knees tested for
    the uncertainty alone (:func:`kneejax.api.hinge_test`, the paper's estimates together)."""
    if named_correction(batch.options):
        yield from _tested(batch, group, results, length)
        return
    judged = [judge(m.session, r, m.params) for m, r in zip(group, results)]
    again = [i for i, (params, _) in enumerate(judged) if params is not group[i].params]
    for i, (m, result) in enumerate(zip(group, results)):
        if i not in again:
            yield _finish(batch, m, result, judged[i][1])
    if not again:
        return
    members = [group[i]._replace(params=judged[i][0]) for i in again]
    try:
        results = estimate_padded([padded_fields(m.session, length) for m in members], [m.calibration for m in members],
                                  members[0].params, group_size(length, batch.n_devices), [m.session.n for m in members])
    except Exception as e:  # the whole call failed: each of its files fails, the batch goes on
        yield from (m.job.failed(e, expected=()) for m in members)
        return
    for i, m, result in zip(again, members, results):
        yield _finish(batch, m, result, judged[i][1])


def _tested(batch: Batch, group: list[Calibrated], results, length: int) -> Iterator[FileOutcome]:
    """:func:`_judged` with a named correction: each member's :func:`kneejax.api.hinge_test`, the
    paper's estimates it needs made in one vmapped call (the members share their thresholds)."""
    tests = [hinge_test_params(m.calibration, m.params) for m in group]
    paper = [i for i, t in enumerate(tests) if t is not None and t is not group[i].params]
    made = {}
    if paper:
        try:
            made = dict(zip(paper, estimate_padded([padded_fields(group[i].session, length) for i in paper],
                                                   [group[i].calibration for i in paper], tests[paper[0]],
                                                   group_size(length, batch.n_devices), [group[i].session.n for i in paper])))
        except Exception as e:  # the whole call failed: each of its files fails, the batch goes on
            yield from (group[i].job.failed(e, expected=()) for i in paper)
    for i, (m, result) in enumerate(zip(group, results)):
        if i in paper and i not in made:
            continue
        paper_result = made.get(i)
        yield _finish(batch, m, result, hinge_test(m.session, m.calibration, result, m.params, run=lambda *_: paper_result))


def _estimate_long(batch: Batch, member: Read) -> Iterator[FileOutcome]:
    """A recording longer than one call: in pieces, on its own (:func:`kneejax.long.estimate_long`)."""
    good, bad = _calibrated(batch, [member])
    yield from bad
    for m in good:
        try:
            result, params, agreement = default_estimate(m.session, m.calibration, m.params, batch.options)
        except Exception as e:  # a bug or an input nobody foresaw: this file fails, the others go on
            yield m.job.failed(e, expected=())
            continue
        yield _finish(batch, m._replace(params=params), result, agreement)


# --------------------------------------------------------------------------- reading ahead
@contextlib.contextmanager
def _reader():
    """The batch's reader thread; reads not started yet are dropped when the batch stops early."""
    pool = ThreadPoolExecutor(1, thread_name_prefix="kneejax-read")
    try:
        yield pool
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _read_ahead(jobs: list[Job], options: EstimateOptions, inputs, prefetch: int) -> Iterator[Read | FileOutcome]:
    """Each job read (a :class:`Read`, or its failed outcome), in order, by a reader thread that
    keeps ``prefetch`` jobs ahead of the consumer (NumPy and the file reads release the GIL)."""
    with _reader() as reader:
        ahead: list = []
        queue = iter(jobs)

        def top_up():
            while len(ahead) < max(1, prefetch) and (job := next(queue, None)) is not None:
                ahead.append((job, reader.submit(_read, job, options, inputs)))

        top_up()
        while ahead:
            job, future = ahead.pop(0)
            top_up()
            try:
                yield future.result()
            except Exception as e:  # a bug or an input nobody foresaw: this file fails, the others go on
                yield job.failed(e)


def estimate_files(jobs, options: EstimateOptions, calibration=None, inputs=(), write: bool = True,
                   prefetch: int = 4, bucket_base: int = BUCKET_BASE, bucket_factor: int = BUCKET_FACTOR) -> Iterator[FileOutcome]:
    """Batch mode: recordings into their CSVs and run records; yields a :class:`FileOutcome` per job
    as soon as its files are written (``write``; else they are in ``outcome.files``).

    ``jobs``: ``(input path, output CSV)`` pairs (those batch mode does not skip, :func:`up_to_date`).
    Each output is what :func:`kneejax.outputs.estimate_file` writes (the same
    checks, warnings, summary and record), but the work is shared:

    * a reader thread reads, validates and orients the next ``prefetch`` recordings while the
      main thread computes (:func:`_read_ahead`);
    * recordings are padded to a handful of lengths (:func:`kneejax.batching.bucket_length`);
      once a bucket has :func:`~kneejax.batching.group_size` recordings (the rest at the end),
      the group is calibrated and estimated in one vmapped call, split over all JAX devices
      (:func:`_estimate_bucket`); a recording longer than one call goes on its own, in pieces.

    A file that fails is reported and the others go on; an output is written only once it is
    complete, so a batch that is stopped loses only the recordings in flight, and a rerun redoes
    exactly those (:func:`up_to_date`).
    """
    jobs = [Job(k, path, out) for k, (path, out) in enumerate(jobs)]
    batch = Batch(options, calibration, method_for(options), write, recording_sharding()[1])
    pending: dict[int, list[Read]] = {}  # padded length -> the jobs read, waiting for their call
    with contextlib.closing(_read_ahead(jobs, options, inputs, prefetch)) as reads:
        for read in reads:
            if isinstance(read, FileOutcome):
                yield read
            elif read.session.n > PIECE:
                yield from _estimate_long(batch, read)
            else:
                length = bucket_length(read.session.n, bucket_base, bucket_factor)
                pending.setdefault(length, []).append(read)
                if len(pending[length]) >= group_size(length, batch.n_devices):
                    yield from _estimate_bucket(batch, pending.pop(length), length)
    for length in sorted(pending):
        yield from _estimate_bucket(batch, pending[length], length)
