"""Background host->device prefetch: a thread samples the next batches and puts them on devices.

    with Prefetcher(sampler.batches(), size=2, sharding=NamedSharding(mesh, P("data"))) as it:
        for step, batch in zip(range(steps), it):
            state = train_step(state, batch)

The queue is bounded (`size` batches on device at most), so the worker never runs ahead of
training by more than that. An exception in the worker is re-raised by the consumer's next
`next()`, with its original traceback; `close()` stops the worker and waits for it.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Iterable, Iterator
from typing import Any

import jax

_POLL_S = 0.1  # how often a blocked put/get rechecks for close() or a dead worker


class _End:
    """Sentinel: the source iterator is exhausted."""


class _Raised:
    def __init__(self, exc: BaseException):
        self.exc = exc


class Prefetcher(Iterator):
    """Iterate over `batches` (pytrees of host arrays), each already put on the devices.

    sharding: None (default device), a Device, a Sharding, or a pytree of those matching each
    batch: passed to `jax.device_put`. size: how many batches may wait on the devices.
    """

    def __init__(self, batches: Iterable[Any], *, size: int = 2, sharding: Any = None):
        if size < 1:
            raise ValueError(f"Prefetcher size must be >= 1, got {size}")
        self._source = iter(batches)
        self._sharding = sharding
        self._queue: queue.Queue = queue.Queue(maxsize=size)
        self._stop = threading.Event()
        self._done = False
        self._thread = threading.Thread(target=self._work, name="gr2jax-prefetch", daemon=True)
        self._thread.start()

    # worker side

    def _put(self, item: Any) -> bool:
        while not self._stop.is_set():
            try:
                self._queue.put(item, timeout=_POLL_S)
                return True
            except queue.Full:
                continue
        return False

    def _work(self) -> None:
        try:
            for batch in self._source:
                if self._stop.is_set():
                    return
                # Block here, in the background, so a queued batch is really on the device.
                on_device = jax.block_until_ready(jax.device_put(batch, self._sharding))
                if not self._put(on_device):
                    return
            self._put(_End())
        except BaseException as e:  # noqa: BLE001  (handed to the consumer, not swallowed)
            self._put(_Raised(e))

    # consumer side

    def __next__(self) -> Any:
        if self._done:
            raise StopIteration
        while True:
            try:
                item = self._queue.get(timeout=_POLL_S)
                break
            except queue.Empty:
                if not self._thread.is_alive() and self._queue.empty():
                    self._done = True
                    raise RuntimeError("prefetch worker stopped without a result") from None
        if isinstance(item, _End):
            self._done = True
            raise StopIteration
        if isinstance(item, _Raised):
            self.close()
            raise item.exc
        return item

    def close(self) -> None:
        """Stop the worker, drop queued batches, wait for the thread. Safe to call twice."""
        self._done = True
        self._stop.set()
        while True:  # unblock a worker waiting on a full queue
            try:
                self._queue.get_nowait()
            except queue.Empty:
                break
        self._thread.join()

    def __enter__(self) -> Prefetcher:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        stop = getattr(self, "_stop", None)  # absent when __init__ failed
        if stop is not None:
            stop.set()
