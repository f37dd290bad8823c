"""Callbacks subscribed to a stream (link messages, samples, mirrored estimates,
snapshots): one implementation for every publisher in the station.

``subscribe(callback)`` returns the function that unsubscribes it (idempotent; a
callback subscribed twice is two subscriptions). ``notify(item)`` calls every
subscriber on the caller's thread, outside the lock, so a subscriber may subscribe,
unsubscribe or publish in turn; one that raises is counted in ``errors`` and the
others still run: a consumer's bug never stops the stream.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Generic, TypeVar

T = TypeVar("T")


class _Entry:
    __slots__ = ("callback",)

    def __init__(self, callback: Callable) -> None:
        self.callback = callback


class Subscribers(Generic[T]):
    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._entries: tuple[_Entry, ...] = ()
        self._errors = 0

    def subscribe(self, callback: Callable[[T], object]) -> Callable[[], None]:
        if not callable(callback):
            raise ValueError("callback must be callable")
        entry = _Entry(callback)
        with self._lock:
            self._entries = (*self._entries, entry)

        def unsubscribe() -> None:
            with self._lock:
                self._entries = tuple(e for e in self._entries if e is not entry)

        return unsubscribe

    def notify(self, item: T) -> None:
        for entry in self._entries:  # a tuple: safe to iterate while others change it
            try:
                entry.callback(item)
            except Exception:
                with self._lock:
                    self._errors += 1

    @property
    def errors(self) -> int:
        with self._lock:
            return self._errors

    def __len__(self) -> int:
        return len(self._entries)
