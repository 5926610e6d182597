"""Decodes off the event loop: a pool of decoder processes with a time limit per decode.

:class:`DecodePool` wraps a ``pebble.ProcessPool``: each decode runs in a worker process that
imported the decoder once (:func:`.worker.warm_up`); one that runs past the time limit is killed
with its worker (a Python thread could not be stopped) and the pool starts a fresh worker. The
event loop only awaits an ``asyncio`` future, so ``/api/health`` and file downloads are answered
while the workers compute. A count of queued and running decodes refuses new work beyond
``max_pending`` rather than letting the queue grow without end.
"""

from __future__ import annotations

import asyncio
import multiprocessing
from concurrent.futures import TimeoutError as FutureTimeout
from typing import Any

from pebble import ProcessPool
from pebble.common import ProcessExpired

from .worker import decode_to_folder, rehearse, warm_up, write_downloads

__all__ = ["DecodePool", "DecodeTimeout", "PoolBusy", "WorkerDied"]


class DecodeTimeout(RuntimeError):
    """A decode ran past the time limit and was cancelled."""


class PoolBusy(RuntimeError):
    """Too many decodes queued or running."""


class WorkerDied(RuntimeError):
    """The worker process ended without an answer (killed, out of memory)."""


class DecodePool:
    def __init__(self, workers: int, max_pending: int, timeout: float):
        # forkserver: the workers start from a clean interpreter, not a copy of a server that
        # may hold a loaded model and the event loop's threads.
        ctx = multiprocessing.get_context("forkserver")
        self.pool = ProcessPool(max_workers=workers, initializer=warm_up, context=ctx)
        self.max_pending = max_pending
        self.timeout = timeout
        self.pending = 0
        # One rehearsal per worker now, while the page loads, rather than on the first click.
        # Its failure would only show as a slower first decode, never as a broken server.
        for _ in range(workers):
            self.pool.schedule(rehearse, timeout=timeout)

    async def decode(self, **kwargs: Any) -> dict[str, Any]:
        """:func:`.worker.decode_to_folder` in a worker; ``ValueError`` as the decoder raised it."""
        if self.pending >= self.max_pending:
            raise PoolBusy(f"{self.pending} decodes are queued or running (at most {self.max_pending}); try again shortly")
        self.pending += 1
        try:
            future = self.pool.schedule(decode_to_folder, kwargs=kwargs, timeout=self.timeout)
            try:
                return await asyncio.wrap_future(future)
            except FutureTimeout:
                raise DecodeTimeout(
                    f"the decode ran past the {self.timeout:g} s limit and was cancelled; "
                    "lower the resolution or simplify the skeleton"
                ) from None
            except ProcessExpired as e:
                raise WorkerDied(f"the decoder process ended without an answer ({e}); try again") from None
        finally:
            self.pending -= 1

    async def downloads(self, out: str) -> list[str]:
        """:func:`.worker.write_downloads` in a worker, under the same time limit."""
        future = self.pool.schedule(write_downloads, args=(out,), timeout=self.timeout)
        try:
            return await asyncio.wrap_future(future)
        except FutureTimeout:
            raise DecodeTimeout(f"writing the download files ran past the {self.timeout:g} s limit") from None
        except ProcessExpired as e:
            raise WorkerDied(f"the decoder process ended without an answer ({e}); decode again") from None

    def close(self) -> None:
        self.pool.stop()
        self.pool.join(timeout=10)
