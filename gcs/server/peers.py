"""Who is behind a loopback connection that a TLS front made (``gcs.server.front``).

A front joins each network client to the server behind it over loopback. Before its
first byte it registers the local end of that loopback connection, which is what the
server behind sees as its client (an ASGI scope's ``client``, a websocket's remote
address), with the network client's address and who it showed it is. ``peer_of``
answers for as long as the connection lasts; a connection without an entry did not
come through a front: a loopback client.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any

from gcs.server.users import Person


@dataclass(frozen=True)
class Peer:
    """A front's client: its address and port, and who it showed it is (the front's
    admission; None for a front that admits every connection)."""

    address: str
    port: int
    person: Person | None = None


_peers: dict[tuple[str, int], Peer] = {}
_lock = threading.Lock()


def _key(client: Any) -> tuple[str, int] | None:
    try:
        return str(client[0]), int(client[1])
    except (TypeError, ValueError, IndexError):
        return None


def register(local: Any, peer: Peer) -> tuple[str, int]:
    """Name ``peer`` as the client behind the loopback connection whose local end is
    ``local`` (``(host, port)``); returns the key to ``unregister``."""
    key = _key(local)
    if key is None:
        raise ValueError(f"not a socket address: {local!r}")
    with _lock:
        _peers[key] = peer
    return key


def unregister(key: tuple[str, int]) -> None:
    with _lock:
        _peers.pop(key, None)


def peer_of(client: Any) -> Peer | None:
    """The network client behind the connection a server sees as ``client``; None when
    it did not come through a front (or is gone)."""
    key = _key(client) if client else None
    if key is None:
        return None
    with _lock:
        return _peers.get(key)
