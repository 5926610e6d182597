"""Worker processes for a stage's independent parts (:func:`run_in_workers`).

A stage that runs one thing at a time leaves one of this machine's two cores idle; its parts
(a seed's model on a test set, a batch of drawings, a skeleton to decode) are independent, so
a pool of single-threaded processes runs them side by side. Each part computes exactly what it
would in one process, so the results do not depend on the worker count or on which worker
took which part.
"""

from __future__ import annotations

import os
from typing import Any, Callable, Sequence

from sketch2minsurf.progress import ENV as PROGRESS_ENV

__all__ = ["run_in_workers"]


def _worker_start(num_threads: int | None, progress_mode: str | None) -> None:
    """A worker process's set-up: its torch threads, and progress as lines (two bars on one
    terminal would overwrite each other)."""
    import threading

    from tqdm import tqdm

    if progress_mode:
        os.environ[PROGRESS_ENV] = progress_mode
    from sketch2minsurf.progress import quiet_library_bars

    quiet_library_bars()
    # tqdm's default lock is a multiprocessing semaphore; a worker stopped after another's failure
    # would leave it behind (a "leaked semaphore" warning at exit). One thread writes per worker.
    tqdm.set_lock(threading.RLock())
    if num_threads is not None:
        import torch

        torch.set_num_threads(num_threads)


def run_in_workers(fn: Callable[..., Any], jobs: Sequence[tuple], workers: int, num_threads: int | None, *,
                   names: Sequence[str], stage: str, meanwhile: Callable[[], None] | None = None,
                   finished: Callable[[int], None] | None = None, preload: Sequence[str] = (),
                   setting: str = "workers") -> list[Any]:
    """``[fn(*job) for job in jobs]``, computed by ``workers`` worker processes of ``num_threads``
    torch threads each (None: torch is not set up), in the order of ``jobs``; ``finished(i)`` is
    called here as job ``i`` ends.

    Workers come from a fork server (a fresh interpreter that has imported torch and nothing
    else ran in) and take the next job when they finish one, so unequal jobs balance out.
    ``meanwhile`` runs in this process while they work. A job that raises stops the others and
    raises its error here (with the worker's traceback as its cause); a worker that dies
    (killed, out of memory) is one error line naming the unfinished jobs and ``setting``, the params key that
    runs the stage in one process. ``preload`` are the modules the fork server imports once
    (``fn``'s module always).
    """
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    from sketch2minsurf.progress import line_mode, log_line

    mode = "lines" if line_mode() == "bar" else None
    threads = f" ({num_threads} thread(s) each)" if num_threads is not None else ""
    log_line(f"{stage}: {len(jobs)} parts on {workers} worker processes{threads}")
    if "forkserver" in multiprocessing.get_all_start_methods():
        # One server process imports torch and this module once and forks every worker from it:
        # the workers start at once and share those pages (two spawned interpreters importing
        # them cost 6 CPU seconds more). A fork of this process instead could inherit torch's
        # thread pools mid-use.
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(list(dict.fromkeys([*preload, fn.__module__])))
    else:
        ctx = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx,
                               initializer=_worker_start, initargs=(num_threads, mode))
    ok = False
    try:
        futures = [pool.submit(fn, *job) for job in jobs]
        if meanwhile is not None:
            meanwhile()
        index = {f: i for i, f in enumerate(futures)}
        for f in as_completed(futures):
            e = f.exception()
            if isinstance(e, BrokenProcessPool):
                # Every unfinished job breaks with the pool; which of them killed its worker is unknown.
                left = [names[i] for g, i in index.items() if not (g.done() and g.exception() is None)]
                raise RuntimeError(f"{stage}: a worker process died ({e}) with {', '.join(left)} unfinished; "
                                   f"rerun with {setting}: 1 to see its error in one process") from e
            if e is not None:
                log_line(f"{stage}: {names[index[f]]} failed in its worker process; stopping the others")
                raise e
            if finished is not None:
                finished(index[f])
        out = [f.result() for f in futures]
        ok = True
        return out
    finally:
        _stop(pool, graceful=ok)


def _stop(pool, graceful: bool) -> None:
    """Shut ``pool`` down; after a failure without waiting for the jobs still running (their
    processes are terminated: the error is known, their results would be thrown away)."""
    if graceful:
        # Every result is in: the workers' interpreters wind down (a second each, torch's
        # teardown) while this process writes the files and logs the run.
        pool.shutdown(wait=False)
        return
    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        if proc.is_alive():
            proc.terminate()
    for proc in procs:
        proc.join(timeout=30)
    pool.shutdown(wait=True)  # the pool's queues are closed once its manager thread has seen the ends
