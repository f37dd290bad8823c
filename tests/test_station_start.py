"""No telemetry lost while the station starts: the parameters arriving (and the
estimator being built for them) never stall the link's receive thread."""

from __future__ import annotations

import numpy as np
from flying import FlyingVehicle, wait_for

from gcs.server.session import StationSession
from gcs.telemetry.link import Link


def test_no_sample_is_lost_while_the_station_starts(tmp_path):
    with FlyingVehicle(speed=1.0, seed=5, max_wall_s=20.0,
                       params={"EXC_PERIOD": 60.0}) as flying:
        link = Link(flying.station_connection).start()
        session = StationSession(link, record_dir=tmp_path / "record").start()
        times: list[float] = []
        session.feed.subscribe(lambda s: times.append(s.t_s))
        try:
            wait_for(lambda: session.snapshot().params.get("EXC_PERIOD") == 60.0, 10.0,
                     "the vehicle's parameters")
            wait_for(lambda: len(times) > 400, 10.0, "4 s of samples after them")
            health = link.health()
        finally:
            session.stop()
            link.stop()
    gaps = np.diff(np.array(times))
    assert health.lost_packets == 0, health
    assert gaps.max() < 0.015, f"a {gaps.max():.3f} s hole in the samples"
