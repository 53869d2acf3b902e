"""Compounding studies: many recordings times many settings, on this machine or a Dask cluster.

A study file (``STUDY.toml``, the same that ``marus study`` runs) names the inputs, the grid of
settings and the references; every (input, setting) pair is a job whose volume and figures land in
the study's output folder. ::

    import marus.study
    table = marus.study.run("study.toml")                   # a local pool sized to the cores

    from dask.distributed import Client, LocalCluster
    with Client(LocalCluster(n_workers=2, threads_per_worker=1)) as client:
        table = marus.study.run("study.toml", client=client)  # each job a Dask task

``run`` returns the rows (a ``pandas.DataFrame`` when pandas is installed, else a list of dicts) and
writes ``results.csv``, ``summary.html`` and, with pandas and pyarrow, ``results.parquet``.

Jobs are keyed by a hash of their input file's content and their setting: a rerun skips every job
already done, and a job that failed (a corrupt input: its row carries the error) is tried again. A
worker that dies mid-job leaves only a temporary file; Dask gives its task to another worker.

On Dask each job is a task calling the wheel's ``run_study_job`` (the GIL released): every worker needs
marus installed and the inputs at the same paths (a shared filesystem). Jobs that may use the GPU
(``backend`` ``gpu`` or ``auto``) run one after the other, each task waiting for the previous one.
The peak memory in a row is its worker process's: run one thread per worker for a job's own.

On a SLURM cluster, with ``dask-jobqueue``::

    from dask_jobqueue import SLURMCluster
    cluster = SLURMCluster(cores=4, processes=1, memory="16GB", walltime="02:00:00")
    cluster.scale(jobs=10)                      # ten SLURM jobs, one Dask worker each
    with Client(cluster) as client:
        marus.study.run("/shared/study.toml", client=client)
"""

import json
import os
import threading
from concurrent.futures import ThreadPoolExecutor

from . import _marus

__all__ = ["run", "jobs"]


def jobs(study):
    """The study's jobs as dicts (``input``, ``setting``, ``key``, ``volume``, ...), and the output
    folder: ``(output, [job], [done row or None])``."""
    output, texts, done, _ = _marus.study_jobs(os.fspath(study))
    return output, [json.loads(t) for t in texts], [json.loads(d) if d else None for d in done]


def _run_job(job_json, output, _after=None):
    """One job (a Dask task): its row as a dict. ``_after`` is the previous GPU job's result, so that
    GPU jobs run one at a time."""
    return json.loads(_marus.run_study_job(job_json, output))


def run(study, client=None, *, workers=None, progress=None):
    """Runs every job of ``study`` not yet done, on ``client`` (a ``dask.distributed.Client``) or, when
    it is ``None``, on ``workers`` threads of this process (default: the cores); returns the rows.

    ``progress(row, done_before)`` sees each row as it comes back (``done_before``: found done)."""
    output, texts, done, may_use_gpu = _marus.study_jobs(os.fspath(study))
    parsed = [json.loads(t) for t in texts]
    rows = [json.loads(d) if d else None for d in done]
    for row in rows:
        if row is not None and progress is not None:
            progress(row, True)
    lock = threading.Lock()

    def finished(index, row):
        with lock:
            rows[index] = row
        if progress is not None:
            progress(row, False)

    todo = [i for i, row in enumerate(rows) if row is None]
    # References first: the others compare with their volumes.
    for wave in ([i for i in todo if parsed[i]["is_reference"]], [i for i in todo if not parsed[i]["is_reference"]]):
        if not wave:
            continue
        gpu = [i for i in wave if may_use_gpu[i]]
        cpu = [i for i in wave if not may_use_gpu[i]]
        if client is None:
            _run_local(texts, output, cpu, gpu, workers or os.cpu_count() or 1, finished)
        else:
            _run_dask(client, texts, parsed, output, cpu, gpu, finished)
    rows_json = [json.dumps(row) for row in rows]
    _marus.write_study_results(output, rows_json)
    return _table(rows, output)


def _run_local(texts, output, cpu, gpu, workers, finished):
    def serial():
        for i in gpu:
            finished(i, _run_job(texts[i], output))

    with ThreadPoolExecutor(max_workers=workers + 1) as pool:
        pending = [pool.submit(serial)]
        pending += [pool.submit(lambda i=i: finished(i, _run_job(texts[i], output))) for i in cpu]
        for future in pending:
            future.result()


def _run_dask(client, texts, parsed, output, cpu, gpu, finished):
    from dask.distributed import as_completed

    futures, index = [], {}
    for i in cpu:
        future = client.submit(_run_job, texts[i], output, key=f"marus-study-{parsed[i]['key']}", retries=3)
        futures.append(future)
        index[future.key] = i
    previous = None
    for i in gpu:
        previous = client.submit(
            _run_job, texts[i], output, previous, key=f"marus-study-{parsed[i]['key']}", retries=3
        )
        futures.append(previous)
        index[previous.key] = i
    for future, row in as_completed(futures, with_results=True):
        finished(index[future.key], row)


def _table(rows, output):
    try:
        import pandas
    except ImportError:
        return rows
    frame = pandas.DataFrame(rows)
    try:
        frame.to_parquet(os.path.join(output, "results.parquet"))
    except ImportError:
        pass
    return frame
