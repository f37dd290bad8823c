"""Who pushed which model, whether the vehicle still flies it, and what the operators
must be told about it.

A push plan is pushed once (docs/architecture.md §6). ``PushLedger`` keeps, per plan,
the push under way or done: a request for a plan whose push is under way waits for
that push and is given its outcome (it is not sent a second time); a request for a
plan already pushed is refused as such; a plan whose push failed may be tried again.

The model the station last pushed (``PushedModel``) flies until something replaces
it, and whoever pushed it is told what did (a ``Notice`` addressed to them, which the
operator log, the REST state and the dashboard show):

- another push by this station (another operator's plan, or the same operator's);
- a commit this station did not make: ``NDI_COMMITS`` read above the push's count
  (another ground station pushed);
- the vehicle's adaptive mode: with ``FTR_ADAPT`` on, the vehicle reflects the model
  it adopted from its onboard estimates in its ``NDI_*`` values, with no commit;
- a reboot: the vehicle booted with its own model.

Values staged by someone else without a commit replace nothing (``NDI_COMMITS`` does
not move and the NDI flies on): they are not a replacement. Thread-safe.
"""

from __future__ import annotations

import threading
from collections import OrderedDict, deque
from collections.abc import Mapping
from dataclasses import dataclass, replace

from gcs.contract import parameters as P
from gcs.server.state import ActionResult, Notice, PushedModel, wall_clock
from gcs.telemetry.params import same_at_f32

PUSHES_KEPT = 64
NOTICES_KEPT = 50


@dataclass
class PushRecord:
    """One plan's push: who asked, when, and (once ``done``) its outcome."""

    plan: str
    who: str
    started_wall_s: float
    done: threading.Event
    result: ActionResult | None = None


class PushLedger:
    """See the module docstring; ``clock()`` is the wall clock."""

    def __init__(self, clock) -> None:
        self._clock = clock
        self._lock = threading.Lock()
        self._pushes: OrderedDict[str, PushRecord] = OrderedDict()
        self._flown: PushedModel | None = None
        self._notices: deque[Notice] = deque(maxlen=NOTICES_KEPT)
        self.pushing = False  # a push of this station is under way (its own values heard)

    # -- pushed once -------------------------------------------------------------------
    def claim(self, plan: str, who: str) -> tuple[PushRecord, bool]:
        """(the record of ``plan``'s push, whether this caller is to push it): True for
        the first request (or a retry after a failure), False while a push of it is
        under way or once it succeeded (then wait for ``record.done``)."""
        with self._lock:
            record = self._pushes.get(plan)
            if record is not None and (not record.done.is_set()
                                       or (record.result is not None and record.result.ok)):
                return record, False
            record = PushRecord(plan, who, self._clock(), threading.Event())
            self._pushes[plan] = record
            self._pushes.move_to_end(plan)
            while len(self._pushes) > PUSHES_KEPT:
                oldest = next(iter(self._pushes))
                if not self._pushes[oldest].done.is_set():
                    break
                del self._pushes[oldest]
            return record, True

    def finish(self, record: PushRecord, result: ActionResult) -> None:
        record.result = result
        record.done.set()

    # -- the flown model ---------------------------------------------------------------
    @property
    def flown(self) -> PushedModel | None:
        with self._lock:
            return self._flown

    def notices(self) -> tuple[Notice, ...]:
        with self._lock:
            return tuple(self._notices)

    def last_push_after(self, wall_s: float) -> PushedModel | None:
        """The station's last push if it was made after ``wall_s`` (what made a plan
        reviewed before it stale), else None."""
        with self._lock:
            flown = self._flown
        return flown if flown is not None and flown.pushed_wall_s > wall_s else None

    def pushed(self, model: PushedModel) -> Notice | None:
        """This station pushed ``model``: it is the flown one; the notice for whoever's
        model it replaced (None: nobody else's)."""
        with self._lock:
            old, self._flown = self._flown, model
        if old is None or old.state != "flown":
            return None
        by = f"{model.who}'s plan {model.plan}"
        self._replace(old, by, model.pushed_wall_s, current=False)
        if old.who == model.who:
            return None  # their own next push: nothing to tell them
        return self._notify(old, by, model.pushed_wall_s)

    def heard(self, name: str, value: float, params: Mapping[str, float]) -> Notice | None:
        """A value the vehicle announced (``params``: what the station knows besides):
        the notice if it shows the flown model replaced by someone else."""
        with self._lock:
            flown, pushing = self._flown, self.pushing
        if flown is None or flown.state != "flown" or pushing:
            return None
        if name == P.COMMITS and value > flown.commits:
            by = (f"a commit this station did not make (NDI_COMMITS {flown.commits} -> "
                  f"{value:g}: another ground station)")
        elif (name in flown.values and not same_at_f32(value, flown.values[name])
              and params.get(P.FTR_ADAPT) == 1.0):
            by = (f"the vehicle's adaptive mode (FTR_ADAPT on: {name} "
                  f"{flown.values[name]:g} -> {value:g})")
        else:
            return None
        now = self._clock()
        if not self._replace(flown, by, now):
            return None
        return self._notify(flown, by, now)

    def rebooted(self, words: str) -> Notice | None:
        """The vehicle rebooted (``words``): the flown model is lost with it."""
        flown = self.flown
        if flown is None or flown.state != "flown":
            return None
        now = self._clock()
        by = f"the vehicle's reboot ({words}): it flies the model it booted with"
        if not self._replace(flown, by, now):
            return None
        return self._notify(flown, by, now)

    def _replace(self, old: PushedModel, by: str, wall_s: float, current: bool = True) -> bool:
        """Mark ``old`` replaced (``current``: it is still the flown record); False if
        someone else did first."""
        with self._lock:
            if current and self._flown is not old:
                return False
            gone = replace(old, state="replaced", replaced_by=by, replaced_wall_s=wall_s)
            if current:
                self._flown = gone
            return True

    def _notify(self, old: PushedModel, by: str, wall_s: float) -> Notice:
        notice = Notice(wall_s, "push", "warn",
                        f"your push of plan {old.plan} ({wall_clock(old.pushed_wall_s)}) was "
                        f"replaced by {by} at {wall_clock(wall_s)}", to=old.who, plan=old.plan)
        with self._lock:
            self._notices.append(notice)
        return notice
