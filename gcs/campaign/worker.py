"""What the campaign installs on the workers of the local cluster it starts."""

from __future__ import annotations

import os
from typing import Any

from distributed import WorkerPlugin


class LowerPriority(WorkerPlugin):
    """Every worker process's scheduling priority lowered by ``nice`` (a worker its
    nanny restarts too), so that a live station on the same machine keeps its cores."""

    name = "gcs-campaign-nice"

    def __init__(self, nice: int) -> None:
        self.nice = nice

    def setup(self, worker: Any) -> None:
        try:
            os.nice(self.nice)
        except OSError:  # not permitted here: the work still runs
            pass
