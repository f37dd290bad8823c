"""The station's side of the MAVLink parameter protocol, and the all-or-nothing model push.

Protocol (DESIGN.md section 5, MAVLink PARAM_* microservice):

    PARAM_REQUEST_LIST            -> one PARAM_VALUE per parameter (param_index, param_count)
    PARAM_REQUEST_READ(id | index) -> PARAM_VALUE
    PARAM_SET(id, value)          -> PARAM_VALUE with the value the vehicle now holds
                                     (unchanged if refused, then also STATUSTEXT "PARAM why")

Every value crosses the wire as a float32 (MAV_PARAM_TYPE_REAL32), so "the vehicle
confirmed what we asked for" is an equality at float32 precision, never at float64.

Model push (DESIGN.md sections 5 and 6). The vehicle stages ``NDI_*`` model values
and applies them together when ``NDI_COMMIT`` is written 1; its read-back is then the
number of commits so far, or -1 if the staged model was refused. A push therefore:

    1. validates every name and value (nothing is sent if one is bad),
    2. reads ``NDI_COMMIT`` (the commit count n before) and the values being replaced,
    3. stages each value with a verified ``set``,
    4. writes ``NDI_COMMIT = 1`` and requires the read-back n + 1 (-1: refused),
    5. reads every staged value back once more.

The NDI never flies half a model: if anything fails before step 4 nothing was
applied, and the staged values are put back (best effort) so that a later commit by
anyone does not apply our half-staged model either.

Retries re-send a request whose answer did not come within ``timeout_s``; the commit
is the one write that is not idempotent (a second ``NDI_COMMIT = 1`` counts twice),
so a lost commit answer is resolved by reading ``NDI_COMMIT`` before writing again.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from numbers import Real
from types import MappingProxyType
from typing import Any, NamedTuple

import numpy as np

from gcs.contract.dialect import STATUSTEXT_CHARS, mavlink
from gcs.contract.parameters import (
    COMMIT,
    MODEL_PREFIX,
    PARAM_ID_MAX_CHARS,
    PARAM_REASON_PREFIX,
    model_param_name,
)
from gcs.estimator.model import ModelParams, RegressionModel

log = logging.getLogger(__name__)


class ParamError(RuntimeError):
    """A parameter operation did not complete as asked."""


class ParamTimeout(ParamError):
    """The vehicle did not answer, after every retry."""


class ParamRefused(ParamError):
    """The vehicle answered with a value other than the one asked for."""

    def __init__(self, name: str, requested: float, actual: float, reason: str = "") -> None:
        self.name = name
        self.requested = float(requested)
        self.actual = float(actual)
        self.reason = reason
        why = f": {reason}" if reason else ""
        super().__init__(
            f"vehicle refused {name}={self.requested:g}{why} (it holds {self.actual:g})"
        )


def f32(value: float) -> float:
    """``value`` as the wire carries it (IEEE float32), back in a Python float."""
    with np.errstate(over="ignore"):
        return float(np.float32(value))


def same_at_f32(a: float, b: float) -> bool:
    """Whether two values are equal once both are float32 (the wire's precision)."""
    return f32(a) == f32(b)


def _text(raw: Any) -> str:
    """A char[] field as str (pymavlink gives str; be lenient with bytes)."""
    if isinstance(raw, bytes | bytearray):
        raw = bytes(raw).split(b"\x00", 1)[0].decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0]


def check_param_name(name: str) -> str:
    """A name the PARAM protocol can carry: ASCII, 1..16 characters (ValueError)."""
    if not isinstance(name, str) or not name or len(name) > PARAM_ID_MAX_CHARS:
        raise ValueError(f"a parameter name is 1..{PARAM_ID_MAX_CHARS} characters, got {name!r}")
    if not name.isascii():
        raise ValueError(f"a parameter name is ASCII, got {name!r}")
    return name


def _check_value(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, Real):
        raise ValueError(f"{name}: value must be a real number, got {value!r}")
    value = float(value)
    if not math.isfinite(value) or not math.isfinite(f32(value)):
        raise ValueError(f"{name}: value must be finite as a float32, got {value!r}")
    return value


# -- a per-request mailbox over the link ---------------------------------------------------
class Inbox:
    """The vehicle's messages of some types, from subscription on, for one request.

    Subscribing *before* sending means an answer faster than our bookkeeping is not
    lost; unsubscribing afterwards means no callback outlives the request. The link
    calls ``_on_message`` on its receive thread; the requester waits in ``get``.
    """

    def __init__(self, link: Any, types: Iterable[str]) -> None:
        self._types = frozenset(types)
        self._queue: queue.Queue[Any] = queue.Queue()
        self._system = _vehicle(link)[0]
        self._unsubscribe: Callable[[], Any] | None = link.subscribe(self._on_message)

    def _on_message(self, msg: Any) -> None:
        try:
            if msg.get_type() not in self._types:
                return
            source = msg.get_srcSystem()
            if source and self._system and source != self._system:
                return  # another vehicle or station on the same link
        except AttributeError:
            return
        self._queue.put(msg)

    def get(self, deadline: float) -> Any | None:
        """The next message, or None once ``time.monotonic()`` passes ``deadline``."""
        remaining = deadline - time.monotonic()
        try:
            if remaining <= 0:
                return self._queue.get_nowait()
            return self._queue.get(timeout=remaining)
        except queue.Empty:
            return None

    def close(self) -> None:
        if self._unsubscribe is not None:
            self._unsubscribe()
            self._unsubscribe = None

    def __enter__(self) -> Inbox:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _vehicle(link: Any) -> tuple[int, int]:
    target = getattr(link, "vehicle", None) or (1, 1)
    return int(target[0]), int(target[1])


class _StatusTexts:
    """STATUSTEXTs seen during one request, chunks joined (MAVLink 2: id, chunk_seq)."""

    def __init__(self) -> None:
        self.texts: list[str] = []
        self._chunks: dict[int, dict[int, str]] = {}

    def add(self, msg: Any) -> None:
        text = _text(getattr(msg, "text", ""))
        text_id = int(getattr(msg, "id", 0) or 0)
        if text_id == 0:
            self.texts.append(text)
            return
        chunks = self._chunks.setdefault(text_id, {})
        chunks[int(getattr(msg, "chunk_seq", 0) or 0)] = text
        if len(text) < STATUSTEXT_CHARS:  # the last chunk is the short one
            self.texts.append("".join(chunks[k] for k in sorted(chunks)))
            del self._chunks[text_id]

    @property
    def unfinished(self) -> bool:
        """Whether a chunked text is still missing its last chunk."""
        return bool(self._chunks)

    def param_reason(self, name: str) -> str:
        """The vehicle's reason for refusing ``name``: a "PARAM ..." text naming it if
        there is one, else the last "PARAM ..." text (a refused commit names the
        model's problems, not NDI_COMMIT)."""
        pending = ["".join(c[k] for k in sorted(c)) for c in self._chunks.values()]
        reasons = [
            t[len(PARAM_REASON_PREFIX):].strip()
            for t in self.texts + pending
            if t.startswith(PARAM_REASON_PREFIX)
        ]
        naming = [r for r in reasons if name in r]
        return (naming or reasons or [""])[-1]


# -- the push's plan and result ------------------------------------------------------------
class DiffRow(NamedTuple):
    """One parameter of a push: what it was, what it becomes, and by how much.

    ``relative_change`` is ``after / before - 1``: -0.2 is a term 20 % smaller with its
    sign kept (as the vehicle reports a motor's change), whatever that sign is; None
    when it has no meaning (``before`` unknown, or zero while ``after`` is not).
    """

    name: str
    before: float | None
    after: float
    relative_change: float | None


def _row(name: str, before: float | None, after: float) -> DiffRow:
    if before is None or not math.isfinite(before):
        return DiffRow(name, before, after, None)
    if before == 0.0:
        return DiffRow(name, before, after, 0.0 if after == 0.0 else None)
    return DiffRow(name, before, after, (after - before) / before)


def validate_push(
    values: Mapping[str, float], model: RegressionModel | None = None
) -> dict[str, float]:
    """The push's ``{name: value}``, checked: ``NDI_*`` names (not ``NDI_COMMIT``),
    finite values, and with ``model`` exactly that model's parameter names. Raises
    ValueError naming the first problem, before anything is sent."""
    if not isinstance(values, Mapping) or not values:
        raise ValueError("a model push needs at least one NDI_* value")
    allowed = (
        None if model is None else {model_param_name(p) for p in model.parameter_names}
    )
    checked: dict[str, float] = {}
    for name, value in values.items():
        check_param_name(name)
        if not name.startswith(MODEL_PREFIX):
            raise ValueError(f"{name!r} is not a model parameter (expected the {MODEL_PREFIX}"
                             " prefix)")
        if name == COMMIT:
            raise ValueError(f"{COMMIT} is written by the push itself, not pushed as a value")
        if allowed is not None and name not in allowed:
            raise ValueError(f"{name!r} is not a parameter of the {model.frame} model "
                             f"({sorted(allowed)})")
        checked[name] = _check_value(name, value)
    return checked


def plan_push(
    current: Mapping[str, float],
    proposed: Mapping[str, float],
    model: RegressionModel | None = None,
) -> list[DiffRow]:
    """The diff a push of ``proposed`` would make over ``current`` (e.g. ``fetch_all()``),
    to show the operator *before* pushing. Pure; raises ValueError exactly when
    ``push_model`` would refuse ``proposed``."""
    checked = validate_push(proposed, model)
    rows = []
    for name, after in checked.items():
        before = current.get(name)
        rows.append(_row(name, None if before is None else float(before), after))
    return rows


def push_values(model: RegressionModel, params: ModelParams | Mapping[str, float]) -> dict:
    """``{"NDI_AR": ..., "NDI_BR": ...}`` for a push, from a ``ModelParams`` or from
    ``{"Ar": ..., "Br": ...}`` named as the model names them."""
    named = params.named(model) if isinstance(params, ModelParams) else dict(params)
    return {model_param_name(p): float(v) for p, v in named.items()}


@dataclass(frozen=True)
class PushResult:
    """A verified model push: the values it replaced and what the vehicle now reads.

    requested:      the values pushed.
    before:         the ``NDI_*`` values read before staging (the staged values, which
                    equal the flown model unless someone staged without committing).
    after:          every pushed name read back after the commit.
    commits_before, commits_after: the ``NDI_COMMIT`` read-backs around the commit.
    """

    requested: Mapping[str, float]
    before: Mapping[str, float]
    after: Mapping[str, float]
    commits_before: int
    commits_after: int

    def __post_init__(self) -> None:
        for name in ("requested", "before", "after"):
            object.__setattr__(self, name, MappingProxyType(dict(getattr(self, name))))

    def diff(self) -> list[DiffRow]:
        """(name, before, after, relative change) per pushed parameter."""
        return [_row(n, self.before.get(n), self.after[n]) for n in self.requested]


# -- the client ------------------------------------------------------------------------------
class ParamClient:
    """Reads, writes and pushes the vehicle's parameters over ``link``.

    ``link`` needs ``mav`` (a pymavlink ``MAVLink`` used to encode), ``send(msg)``,
    ``subscribe(callback) -> unsubscribe`` and ``vehicle`` (target system, component).
    ``timeout_s`` is the wait for each answer; ``retries`` is how many times a request
    is sent before giving up (3: the first send and two more). A refusal is an answer
    and is never retried. ``reason_wait_s`` is how long a refusal waits for its
    STATUSTEXT when the PARAM_VALUE came first.
    """

    def __init__(
        self, link: Any, timeout_s: float = 1.0, retries: int = 3, reason_wait_s: float = 0.1
    ) -> None:
        if not (isinstance(timeout_s, Real) and 0.0 < timeout_s < math.inf):
            raise ValueError(f"timeout_s must be positive and finite, got {timeout_s!r}")
        if isinstance(retries, bool) or not isinstance(retries, int) or retries < 1:
            raise ValueError(f"retries is the number of sends, at least 1; got {retries!r}")
        if not (isinstance(reason_wait_s, Real) and 0.0 <= reason_wait_s < math.inf):
            raise ValueError(f"reason_wait_s must be >= 0, got {reason_wait_s!r}")
        self.link = link
        self.timeout_s = float(timeout_s)
        self.retries = retries
        self.reason_wait_s = float(reason_wait_s)
        self._lock = threading.RLock()  # one operation at a time: a push is not interleaved

    # -- encoding ----------------------------------------------------------------------
    def _send_read(self, name: str = "", index: int = -1) -> None:
        ts, tc = _vehicle(self.link)
        self.link.send(self.link.mav.param_request_read_encode(ts, tc, name.encode(), index))

    def _send_set(self, name: str, value: float) -> None:
        ts, tc = _vehicle(self.link)
        self.link.send(self.link.mav.param_set_encode(
            ts, tc, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32))

    def _wait_value(
        self, inbox: Inbox, name: str, texts: _StatusTexts, ignore: Callable[[float], bool]
        | None = None,
    ) -> float | None:
        """The next PARAM_VALUE of ``name`` within ``timeout_s`` (None if none came)."""
        deadline = time.monotonic() + self.timeout_s
        while (msg := inbox.get(deadline)) is not None:
            if msg.get_type() == "STATUSTEXT":
                texts.add(msg)
            elif _text(msg.param_id) == name:
                value = float(msg.param_value)
                if ignore is None or not ignore(value):
                    return value
        return None

    def _reason(self, inbox: Inbox, name: str, texts: _StatusTexts) -> str:
        """The refusal's STATUSTEXT, waiting briefly if it follows the PARAM_VALUE."""
        deadline = time.monotonic() + self.reason_wait_s
        while not texts.param_reason(name) or texts.unfinished:
            msg = inbox.get(deadline)
            if msg is None:
                break
            if msg.get_type() == "STATUSTEXT":
                texts.add(msg)
        return texts.param_reason(name)

    def _timeout(self, what: str, name: str, texts: _StatusTexts) -> ParamTimeout:
        said = texts.param_reason(name)
        said = f"; the vehicle said: {said}" if said else ""
        return ParamTimeout(
            f"no PARAM_VALUE for {name} after {self.retries} {what} "
            f"({self.timeout_s:g} s each){said}"
        )

    # -- reading -----------------------------------------------------------------------
    def fetch_all(self) -> dict[str, float]:
        """Every parameter, in the vehicle's index order.

        Requests the list, collects PARAM_VALUEs by index until ``param_count`` are in
        (or the vehicle is quiet for ``timeout_s``), then asks for each missing index
        by PARAM_REQUEST_READ. Raises ParamTimeout if the list is never answered and
        ParamError naming the missing indices if some stay missing.
        """
        with self._lock, Inbox(self.link, {"PARAM_VALUE"}) as inbox:
            received: dict[int, tuple[str, float]] = {}
            state: dict[str, int | None] = {"count": None}

            def collect(wanted: Callable[[], bool]) -> None:
                hard_stop = time.monotonic() + 30.0 * self.timeout_s  # a chatty vehicle
                while wanted() and time.monotonic() < hard_stop:
                    msg = inbox.get(time.monotonic() + self.timeout_s)
                    if msg is None:
                        return  # quiet for timeout_s
                    count, index = int(msg.param_count), int(msg.param_index)
                    if count > 0:
                        state["count"] = count
                    if 0 <= index < count:
                        received[index] = (_text(msg.param_id), float(msg.param_value))

            def missing() -> list[int]:
                count = state["count"]
                return [] if count is None else [i for i in range(count) if i not in received]

            def incomplete() -> bool:
                return state["count"] is None or bool(missing())

            for _ in range(self.retries):
                ts, tc = _vehicle(self.link)
                self.link.send(self.link.mav.param_request_list_encode(ts, tc))
                collect(incomplete)
                if state["count"] is not None:
                    break
            if state["count"] is None:
                raise ParamTimeout(
                    f"no PARAM_VALUE answered PARAM_REQUEST_LIST after {self.retries} "
                    f"requests ({self.timeout_s:g} s each)"
                )
            for _ in range(self.retries):
                if not missing():
                    break
                for index in missing():
                    self._send_read(index=index)
                collect(incomplete)
            if missing():
                lost = missing()
                raise ParamError(
                    f"{len(lost)} of {state['count']} parameters never arrived after "
                    f"{self.retries} requests by index: indices {lost}"
                )
            return {name: value for _, (name, value) in sorted(received.items())}

    def read(self, name: str) -> float:
        """One parameter's value (PARAM_REQUEST_READ by name)."""
        check_param_name(name)
        with self._lock, Inbox(self.link, {"PARAM_VALUE", "STATUSTEXT"}) as inbox:
            texts = _StatusTexts()
            for _ in range(self.retries):
                self._send_read(name)
                value = self._wait_value(inbox, name, texts)
                if value is not None:
                    return value
            raise self._timeout("requests", name, texts)

    # -- writing -----------------------------------------------------------------------
    def set(self, name: str, value: float) -> float:
        """Write one parameter and return the value the vehicle confirmed.

        Raises ParamRefused (with the vehicle's STATUSTEXT reason if one came) when the
        confirmed value differs from ``value`` at float32 precision, ParamTimeout when
        no PARAM_VALUE of ``name`` came after every retry, ValueError for a name or
        value the protocol cannot carry.
        """
        check_param_name(name)
        value = _check_value(name, value)
        with self._lock, Inbox(self.link, {"PARAM_VALUE", "STATUSTEXT"}) as inbox:
            texts = _StatusTexts()
            for _ in range(self.retries):
                self._send_set(name, value)
                actual = self._wait_value(inbox, name, texts)
                if actual is None:
                    continue
                if same_at_f32(actual, value):
                    return actual
                raise ParamRefused(name, value, actual, self._reason(inbox, name, texts))
            raise self._timeout("sets", name, texts)

    # -- the model push ----------------------------------------------------------------
    def push_model(
        self,
        values: Mapping[str, float],
        model: RegressionModel | None = None,
        restore_on_failure: bool = True,
    ) -> PushResult:
        """Stage ``values`` (``{"NDI_BR": ...}``), commit them together, verify.

        Raises ValueError before sending anything if a name or value is bad (see
        ``validate_push``); ParamRefused if a value or the commit is refused;
        ParamTimeout / ParamError if the vehicle stops answering or reads back other
        values. On a failure before the commit landed, the NDI still flies its old
        model; with ``restore_on_failure`` the staged values are also put back.
        """
        checked = validate_push(values, model)
        with self._lock:
            commits_before = self._commit_count(self.read(COMMIT))
            before = {name: self.read(name) for name in checked}
            staged: list[str] = []
            try:
                for name, value in checked.items():
                    staged.append(name)
                    self.set(name, value)
                commits_after = self._commit(commits_before)
            except ParamError:
                if restore_on_failure:
                    self._restore({n: before[n] for n in staged})
                raise
            after = {name: self.read(name) for name in checked}
            wrong = [n for n in checked if not same_at_f32(after[n], checked[n])]
            if wrong:
                raise ParamError(
                    "after the commit the vehicle reads "
                    + ", ".join(f"{n}={after[n]:g} (pushed {checked[n]:g})" for n in wrong)
                )
            return PushResult(checked, before, after, commits_before, commits_after)

    @staticmethod
    def _commit_count(value: float) -> int:
        if not math.isfinite(value) or value != round(value) or value < -1:
            raise ParamError(f"{COMMIT} reads {value:g}: not a commit count")
        return int(value)

    def _commit(self, before: int) -> int:
        """Write ``NDI_COMMIT = 1`` once and return the new commit count (``before`` + 1).

        A commit answer that did not come is resolved by reading ``NDI_COMMIT`` before
        writing again: re-sending a commit that landed would commit twice.
        """

        def landed(value: float) -> bool:
            return value == before + 1 if before >= 0 else value >= 1

        def stale(value: float) -> bool:
            # the count before our commit (e.g. the answer to our own read): not an answer
            return before >= 0 and value == before

        with Inbox(self.link, {"PARAM_VALUE", "STATUSTEXT"}) as inbox:
            texts = _StatusTexts()
            for _ in range(self.retries):
                self._send_set(COMMIT, 1.0)
                value = self._wait_value(inbox, COMMIT, texts, ignore=stale)
                if value is None:
                    try:
                        value = self.read(COMMIT)
                    except ParamTimeout:
                        continue
                    if stale(value) or (before < 0 and value == -1):
                        continue  # the commit never arrived (or, refused again, harmlessly)
                if landed(value):
                    return int(value)
                if value == -1:
                    raise ParamRefused(COMMIT, 1.0, -1.0, self._reason(inbox, COMMIT, texts)
                                       or "the vehicle refused the staged model")
                raise ParamError(
                    f"{COMMIT} went from {before} to {value:g}, expected {before + 1}: "
                    "did another station commit at the same time?"
                )
            raise self._timeout("commit writes", COMMIT, texts)

    def _restore(self, values: dict[str, float]) -> None:
        """Put staged values back after a failed push; best effort, never raises."""
        for name, value in values.items():
            try:
                self.set(name, value)
            except (ParamError, ValueError) as exc:
                log.warning("could not restore staged %s=%g after a failed push: %s",
                            name, value, exc)
