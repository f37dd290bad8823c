"""Packet loss from MAVLink's 8-bit sequence numbers, with wrap, reordering and
duplicates told apart.

Each sender numbers its packets 0..255, then 0 again. For a packet with number s after
the newest number n seen from the same sender:

- ``s`` ahead of ``n`` by ``d`` (1 <= d < 128, modulo 256): the ``d - 1`` numbers in
  between are missing, for now;
- ``s`` behind ``n`` (within the last 128): a late packet, overtaken on the way. If its
  number was missing it is found (no longer lost); if it was already received it is a
  duplicate;
- ``s == n``: a duplicate.

A jump of 128 or more forward cannot be told from a late packet (it is taken as
one); after a silence longer than ``resync_s`` the 8-bit number may have wrapped any
number of times, so the count restarts from ``s`` (``resyncs`` counts how often)
instead of guessing.
``loss_percent`` = missing / (missing + received).
"""

from __future__ import annotations

from dataclasses import dataclass

MODULUS = 256
WINDOW = MODULUS // 2


@dataclass(frozen=True)
class SequenceStats:
    received: int
    lost: int
    late: int
    duplicates: int
    resyncs: int

    @property
    def loss_percent(self) -> float:
        total = self.received + self.lost
        return 100.0 * self.lost / total if total else 0.0


class _Sender:
    __slots__ = ("newest", "seen", "last_time")

    def __init__(self, seq: int, t: float) -> None:
        self.newest = seq
        # per number of the last window: True arrived, False missing, None before the
        # count started (a packet from then is late, but was never counted lost)
        self.seen: list[bool | None] = [None] * MODULUS
        self.seen[seq] = True
        self.last_time = t


class SequenceCounter:
    """Counts received, lost, late and duplicated packets per sender (not thread-safe:
    the caller serializes)."""

    def __init__(self, resync_s: float = 0.5) -> None:
        self.resync_s = float(resync_s)
        self._senders: dict[tuple[int, int], _Sender] = {}
        self.received = self.lost = self.late = self.duplicates = self.resyncs = 0

    def add(self, sender: tuple[int, int], seq: int, t: float) -> None:
        """One packet numbered ``seq`` from ``sender`` at time ``t`` (s, any clock)."""
        state = self._senders.get(sender)
        if state is None:
            self._senders[sender] = _Sender(seq, t)
            self.received += 1
            return
        ahead = (seq - state.newest) % MODULUS
        silent = t - state.last_time > self.resync_s
        state.last_time = t
        if silent:
            self._senders[sender] = _Sender(seq, t)
            self.resyncs += 1
            self.received += 1
        elif ahead == 0:
            self.duplicates += 1
        elif ahead < WINDOW:
            for k in range(1, ahead):  # the numbers jumped over are missing, for now
                state.seen[(state.newest + k) % MODULUS] = False
            state.seen[seq] = True
            state.newest = seq
            self.lost += ahead - 1
            self.received += 1
        elif state.seen[seq]:  # behind the newest, and had arrived already
            self.duplicates += 1
        else:  # behind the newest and not seen until now: late, not lost
            if state.seen[seq] is False:
                self.lost -= 1
            state.seen[seq] = True
            self.late += 1
            self.received += 1

    @property
    def stats(self) -> SequenceStats:
        return SequenceStats(self.received, self.lost, self.late, self.duplicates,
                             self.resyncs)
