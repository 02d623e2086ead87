"""Bounded message streams: async iterators that never block the receiver.

A stream holds at most ``maxsize`` items. When a new item arrives at a full stream the
*oldest* item is dropped and ``dropped`` is incremented, so a slow consumer sees the freshest
data and the link's receive path never waits on it. Streams end (``StopAsyncIteration``, or
:class:`StreamClosed` from :meth:`MessageStream.get`) when closed, e.g. when their connection
closes.
"""

from __future__ import annotations

import asyncio
from collections import deque
from collections.abc import Callable
from typing import Generic, TypeVar

T = TypeVar("T")


class StreamClosed(Exception):
    """The stream was closed (its connection is gone or the consumer closed it)."""


class MessageStream(Generic[T]):
    """A bounded, drop-oldest queue read with ``await get(timeout_s)`` or ``async for``.

    ``idle_timeout_s`` bounds each wait of ``async for`` (``TimeoutError`` when nothing came
    in that long); ``None`` waits until an item arrives or the stream is closed.
    ``on_close`` is called once when the stream is closed (used to unsubscribe).
    """

    def __init__(
        self,
        *,
        maxsize: int = 1000,
        idle_timeout_s: float | None = None,
        on_close: Callable[[MessageStream[T]], None] | None = None,
    ) -> None:
        if maxsize < 1:
            raise ValueError(f"maxsize must be at least 1, got {maxsize}")
        if idle_timeout_s is not None and idle_timeout_s <= 0:
            raise ValueError(f"idle_timeout_s must be positive or None, got {idle_timeout_s}")
        self.maxsize = maxsize
        self.idle_timeout_s = idle_timeout_s
        self.dropped = 0
        """Items discarded because the stream was full (oldest first)."""
        self.received = 0
        """Items ever put into the stream."""
        self._items: deque[T] = deque()
        self._ready = asyncio.Event()
        self._closed = False
        self._on_close = on_close

    def __len__(self) -> int:
        return len(self._items)

    @property
    def closed(self) -> bool:
        return self._closed

    def put(self, item: T) -> None:
        """Add ``item`` without waiting; drops the oldest item when full."""
        if self._closed:
            return
        if len(self._items) >= self.maxsize:
            self._items.popleft()
            self.dropped += 1
        self._items.append(item)
        self.received += 1
        self._ready.set()

    def get_nowait(self) -> T | None:
        """The oldest item, or ``None`` when the stream is empty."""
        if not self._items:
            return None
        item = self._items.popleft()
        if not self._items:
            self._ready.clear()
        return item

    async def get(self, timeout_s: float | None) -> T:
        """The oldest item, waiting at most ``timeout_s`` seconds (``None``: until one arrives
        or the stream closes). Raises ``TimeoutError`` or :class:`StreamClosed`."""
        while True:
            item = self.get_nowait()
            if item is not None:
                return item
            if self._closed:
                raise StreamClosed("stream closed")
            if timeout_s is None:
                await self._ready.wait()
            else:
                if timeout_s <= 0:
                    raise TimeoutError("no message")
                async with asyncio.timeout(timeout_s):
                    await self._ready.wait()

    async def get_or_none(self, timeout_s: float | None) -> T | None:
        """Like :meth:`get` but returns ``None`` on timeout."""
        try:
            return await self.get(timeout_s)
        except TimeoutError:
            return None

    def close(self) -> None:
        """End the stream: pending items stay readable, then iteration stops."""
        if self._closed:
            return
        self._closed = True
        self._ready.set()
        if self._on_close is not None:
            self._on_close(self)

    def __aiter__(self) -> MessageStream[T]:
        return self

    async def __anext__(self) -> T:
        try:
            return await self.get(self.idle_timeout_s)
        except StreamClosed:
            raise StopAsyncIteration from None

    def __enter__(self) -> MessageStream[T]:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    async def __aenter__(self) -> MessageStream[T]:
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.close()
