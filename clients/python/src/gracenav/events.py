"""Live events from navd: an iterator over a Zenoh subscription, and a
callback form that runs in a thread of its own.

Zenoh calls a subscriber's callback on one of its own threads, where network
calls can deadlock (ZENOH.md); so the subscription only queues payloads, and
decoding and the user's code run in the caller's thread (or the watcher's).
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable, Iterator
from types import TracebackType

import zenoh

from .errors import ProtocolError
from .messages import Event, event

log = logging.getLogger(__name__)

# Put on the queue by close(): wakes a blocked reader, which then stops.
_CLOSED = object()


class EventStream:
    """The events published on a key expression, in arrival order.

    Iterate it (blocks until the next event; ends when closed) or call
    :meth:`get` with a timeout. An event that does not decode is logged and
    skipped, as the protocol's versioning policy asks of subscribers. Use it
    as a context manager, or call :meth:`close`.
    """

    def __init__(self, session: zenoh.Session, key_expr: str) -> None:
        self.key_expr = key_expr
        self._queue: queue.SimpleQueue[object] = queue.SimpleQueue()
        self._closed = False
        self._subscriber = session.declare_subscriber(key_expr, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        self._queue.put(sample.payload.to_bytes())

    def get(self, timeout: float | None = None) -> Event | None:
        """The next event, waiting at most ``timeout`` seconds (``None``:
        forever); ``None`` if none came in time or the stream is closed."""
        while True:
            try:
                item = self._queue.get(timeout=timeout)
            except queue.Empty:
                return None
            if item is _CLOSED:
                self._queue.put(_CLOSED)
                return None
            assert isinstance(item, bytes)
            try:
                return event(item)
            except ProtocolError as e:
                log.warning("event on %s dropped: %s", self.key_expr, e)

    def __iter__(self) -> Iterator[Event]:
        return self

    def __next__(self) -> Event:
        if self._closed:
            raise StopIteration
        ev = self.get()
        if ev is None:
            raise StopIteration
        return ev

    def close(self) -> None:
        """Stop receiving; a blocked iteration ends."""
        if not self._closed:
            self._closed = True
            self._subscriber.undeclare()
            self._queue.put(_CLOSED)

    def __enter__(self) -> EventStream:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


class EventWatch:
    """Calls ``callback`` with every event of ``stream``, in a daemon thread
    of its own (so the callback may use the :class:`~gracenav.Client`). An
    exception in the callback is logged and the watch goes on. Stop it with
    :meth:`close` or as a context manager."""

    def __init__(self, stream: EventStream, callback: Callable[[Event], None]) -> None:
        self._stream = stream
        self._callback = callback
        self._thread = threading.Thread(target=self._run, name=f"gracenav events {stream.key_expr}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        for ev in self._stream:
            try:
                self._callback(ev)
            except Exception:
                log.exception("event callback failed on %s", ev)

    def close(self) -> None:
        """Stop the subscription and wait for the callback thread to end
        (unless called from the callback itself)."""
        self._stream.close()
        if threading.current_thread() is not self._thread:
            self._thread.join()

    def __enter__(self) -> EventWatch:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
