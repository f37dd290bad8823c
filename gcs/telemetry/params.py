"""The station's side of the MAVLink parameter protocol, and the all-or-nothing model push.

Protocol (docs/architecture.md §5, MAVLink PARAM_* microservice):

    PARAM_REQUEST_LIST            -> one PARAM_VALUE per parameter (param_index, param_count)
    PARAM_REQUEST_READ(id | index) -> PARAM_VALUE
    PARAM_SET(id, value, type)    -> PARAM_VALUE with the value the vehicle now holds
                                     (unchanged if refused, then also a STATUSTEXT
                                     "PARAM <name>=<value> <why>")

Values and types. A REAL32 crosses the wire as a float32, so "the vehicle confirmed
what we asked for" is an equality at float32 precision, never at float64. An integer
parameter (INT32 in the contract, whatever type a vehicle declares otherwise) is put
in the float field bytewise, or cast for ArduPilot (``gcs.contract.parameters``:
``bytewise_encoding`` of the autopilot the link heard, ``encode_value`` /
``decode_value``), and must be whole: a fraction is a ValueError before anything is
sent.

Other clients on the link. Every PARAM_VALUE is broadcast: another ground station's
PARAM_REQUEST_LIST, a value announced after someone else's set, all arrive in the
middle of our set. So, as QGroundControl and MAVProxy do, a PARAM_VALUE answers our
set only when it carries the value we set; one with another value is noted and the
wait goes on, and the set is sent again when the answer window closes. It is a
refusal when the vehicle's refusal STATUSTEXT names our name *and value* (another
client's refusal names its own), or when every retry has passed with another value
heard; a set with no PARAM_VALUE of its name at all times out.

Model push (docs/architecture.md §5 and §6). The vehicle stages ``NDI_*`` model values
and applies them together when ``NDI_COMMIT`` is written 1. ``NDI_COMMIT`` is an
idempotent trigger: it reads 1 while the staged model is the one flown and 0 while
staged values wait (or were refused); writing 1 again applies nothing, so the write
is retried like any other set. ``NDI_COMMITS`` (read-only) counts the commits. A push:

    1. validates every name and value (nothing is sent if one is bad),
    2. reads ``NDI_COMMITS`` and the values being replaced,
    3. stages each value with a verified ``set``,
    4. writes ``NDI_COMMIT = 1`` with a verified ``set`` (echo 1: applied; a refusal
       comes back as 0 and a STATUSTEXT naming the model's problems),
    5. reads every staged value back, then ``NDI_COMMIT`` (1: those values are the
       ones flown) and ``NDI_COMMITS`` (for the record: one more, unless the push
       changed nothing flown).

The NDI never flies half a model: if anything fails before step 4 nothing was
applied, and the staged values are put back (with the same verified ``set``) so that
a later commit by anyone does not apply our half-staged model either; how the
putting back went is part of the error's message.

A vehicle that reboots in the middle of a push has lost what was staged (and booted
with its own model): staging on, then committing, would fly a model that is half
what it booted with and half ours. The client's ``gate()`` (given by the caller, who
sees the reboot: ``gcs.telemetry.reboot``) is asked before every send of a set,
retries included, and before the commit: it may hold the send while the vehicle's
boot is in doubt (it fell silent), and once it says why not (it rebooted), the set
or push stops with ``ParamInterrupted``, before the commit, and puts nothing back
(the values to put back were the old boot's). What is left: a set sent just before
the vehicle fell silent may still reach it after its reboot (a radio that buffered
it); the re-read shows such a value staged, and ``NDI_COMMIT`` reads 0 while it
waits.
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

from gcs.contract.dialect import STATUSTEXT_CHARS, text_field
from gcs.contract.parameters import (
    COMMIT,
    COMMITS,
    MODEL_PREFIX,
    PARAM_ID_MAX_CHARS,
    PARAM_REASON_PREFIX,
    REAL32,
    bytewise_encoding,
    decode_value,
    encode_value,
    is_fixed,
    is_integer_type,
    model_param_name,
    param_type,
    refusal_head,
    value_text,
)
from gcs.estimator.model import ModelParams, RegressionModel

log = logging.getLogger(__name__)


class ParamError(RuntimeError):
    """A parameter operation did not complete as asked.

    ``restored``: after a failed push, whether the staged values were put back (None:
    not tried; the message says the same in words).
    """

    restored: bool | None = None


class ParamTimeout(ParamError):
    """The vehicle did not answer, after every retry."""


class ParamInterrupted(ParamError):
    """The push stopped before its commit because the vehicle rebooted meanwhile
    (``push_model``'s ``interrupted``): nothing was committed."""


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

    def __init__(self, link: Any, types: Iterable[str], component: bool = False) -> None:
        """``component``: only messages from the vehicle's own component (the
        autopilot's answers, not a camera's on the same system)."""
        self._types = frozenset(types)
        self._queue: queue.Queue[Any] = queue.Queue()
        self._system, vehicle_component = _vehicle(link)
        self._component = vehicle_component if component else 0
        self._unsubscribe: Callable[[], Any] | None = link.subscribe(self._on_message)

    def _on_message(self, msg: Any) -> None:
        try:
            if msg.get_type() not in self._types:
                return
            source = msg.get_srcSystem()
            if source and self._system and source != self._system:
                return  # another vehicle or station on the same link
            if self._component and msg.get_srcComponent() != self._component:
                return  # another component of the vehicle's system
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
        text = text_field(getattr(msg, "text", ""))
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

    def _all(self, pending: bool) -> list[str]:
        unfinished = ["".join(c[k] for k in sorted(c)) for c in self._chunks.values()]
        return self.texts + (unfinished if pending else [])

    def refusal(self, head: str, pending: bool = False) -> str | None:
        """The reason of the refusal that starts with ``head`` (``refusal_head``: our
        name and value), without the head; None if none came (whole, unless
        ``pending``: a text still missing chunks counts too)."""
        for text in reversed(self._all(pending)):
            if text.startswith(head):
                return text[len(head):].strip()
        return None

    def param_reason(self, name: str) -> str:
        """The vehicle's last "PARAM ..." text that names ``name`` (a vehicle that words
        its refusals otherwise), "" if none."""
        reasons = [t[len(PARAM_REASON_PREFIX):].strip() for t in self._all(pending=True)
                   if t.startswith(PARAM_REASON_PREFIX) and name in t]
        return (reasons or [""])[-1]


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
    """The push's ``{name: value}``, checked: ``NDI_*`` model terms (not ``NDI_COMMIT``,
    a gain or the commit counter), finite values, and with ``model`` exactly that
    model's parameter names. Raises ValueError naming the first problem, before
    anything is sent."""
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
        if is_fixed(name):  # a gain, the commit counter: not a model term
            raise ValueError(f"{name!r} is not a model parameter (a model term is staged "
                             f"until {COMMIT}; {name} is not)")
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
    commits_before, commits_after: ``NDI_COMMITS`` around the push: one more when the
                    push changed the flown model, the same when it did not (its values
                    were flown already), more if another station committed meanwhile.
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
MAX_TYPES_KEPT = 4096
"""Parameter types learnt from PARAM_VALUEs, at most (a vehicle has a few hundred)."""


class ParamClient:
    """Reads, writes and pushes the vehicle's parameters over ``link``.

    ``link`` needs ``mav`` (a pymavlink ``MAVLink`` used to encode), ``send(msg)``,
    ``subscribe(callback) -> unsubscribe`` and ``vehicle`` (target system, component);
    ``autopilot`` (the vehicle's MAV_AUTOPILOT, None until heard) if it has it.
    ``timeout_s`` is the wait for each answer; ``retries`` is how many times a request
    is sent before giving up (3: the first send and two more). ``reason_wait_s`` is how
    long a refusal concluded from the retries waits for its STATUSTEXT. ``gate()``:
    asked before each send of a set (module docstring): None to send, or why not.
    """

    def __init__(
        self, link: Any, timeout_s: float = 1.0, retries: int = 3, reason_wait_s: float = 0.1,
        gate: Callable[[], str | None] | None = None,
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
        self.gate = gate
        self._lock = threading.RLock()  # one operation at a time: a push is not interleaved
        self._types: dict[str, int] = {}  # name -> MAV_PARAM_TYPE the vehicle declared

    def _gate(self) -> str | None:
        return self.gate() if self.gate is not None else None

    # -- encoding ----------------------------------------------------------------------
    def _bytewise(self) -> bool:
        return bytewise_encoding(getattr(self.link, "autopilot", None))

    def wire_type(self, name: str) -> int:
        """The MAV_PARAM_TYPE a set of ``name`` declares: the contract's for its own
        names, else the type the vehicle declared for it, else REAL32."""
        known = param_type(name)
        return known if known is not None else self._types.get(name, REAL32)

    def _value(self, msg: Any) -> tuple[str, float]:
        """(name, value) of a PARAM_VALUE, decoded by the type it declares."""
        name = text_field(msg.param_id)
        declared = int(msg.param_type)
        if name in self._types or len(self._types) < MAX_TYPES_KEPT:
            self._types[name] = declared
        return name, decode_value(float(msg.param_value), declared, self._bytewise())

    def _inbox(self, types: Iterable[str]) -> Inbox:
        return Inbox(self.link, types, component=True)

    def _send_read(self, name: str = "", index: int = -1) -> None:
        ts, tc = _vehicle(self.link)
        self.link.send(self.link.mav.param_request_read_encode(ts, tc, name.encode(), index))

    def _send_set(self, name: str, raw: float, declared: int) -> None:
        ts, tc = _vehicle(self.link)
        self.link.send(self.link.mav.param_set_encode(ts, tc, name.encode(), raw, declared))

    def _wait_value(self, inbox: Inbox, name: str, texts: _StatusTexts) -> float | None:
        """The next PARAM_VALUE of ``name`` within ``timeout_s`` (None if none came)."""
        deadline = time.monotonic() + self.timeout_s
        while (msg := inbox.get(deadline)) is not None:
            if msg.get_type() == "STATUSTEXT":
                texts.add(msg)
                continue
            heard, value = self._value(msg)
            if heard == name:
                return value
        return None

    def _reason(self, inbox: Inbox, name: str, head: str, texts: _StatusTexts) -> str:
        """The refusal's STATUSTEXT, waiting briefly for it (or its last chunks)."""
        deadline = time.monotonic() + self.reason_wait_s
        while texts.refusal(head) is None or texts.unfinished:
            msg = inbox.get(deadline)
            if msg is None:
                break
            if msg.get_type() == "STATUSTEXT":
                texts.add(msg)
        found = texts.refusal(head, pending=True)
        return found if found is not None else texts.param_reason(name)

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
        with self._lock, self._inbox({"PARAM_VALUE"}) as inbox:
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
                        received[index] = self._value(msg)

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
        """One parameter's value (PARAM_REQUEST_READ by name): any PARAM_VALUE of it
        answers, whoever asked, since each says what the vehicle holds now."""
        check_param_name(name)
        with self._lock, self._inbox({"PARAM_VALUE", "STATUSTEXT"}) as inbox:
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

        Set-and-verify (module docstring): only a PARAM_VALUE carrying ``value`` (at
        float32 precision; exactly, for an integer) answers; the set is sent again
        when none came within ``timeout_s``. Raises ParamRefused when the vehicle's
        STATUSTEXT refuses this very value (at once, with its reason), or when every
        retry saw the parameter hold another value; ParamTimeout when no PARAM_VALUE
        of ``name`` came at all; ValueError for a name or value the protocol cannot
        carry (a fraction for an integer parameter), before anything is sent.
        ``gate()`` is asked before each send (module docstring): once it says why not,
        ParamInterrupted, and nothing more is sent.
        """
        check_param_name(name)
        value = _check_value(name, value)
        declared = self.wire_type(name)
        integer = is_integer_type(declared)
        if integer and value != round(value):
            raise ValueError(f"{name} is an integer parameter: {value:g} is not a whole "
                             "number")
        raw = encode_value(value, declared, self._bytewise())  # ValueError: does not fit
        head = refusal_head(name, value_text(value, integer))

        def ours(actual: float) -> bool:
            return actual == value if integer else same_at_f32(actual, value)

        with self._lock, self._inbox({"PARAM_VALUE", "STATUSTEXT"}) as inbox:
            texts = _StatusTexts()
            other: float | None = None  # the last other value heard
            for _ in range(self.retries):
                why = self._gate()
                if why:  # a retry would land in the rebooted vehicle: not sent
                    raise ParamInterrupted(f"{why}, while setting {name}")
                self._send_set(name, raw, declared)
                deadline = time.monotonic() + self.timeout_s
                while (msg := inbox.get(deadline)) is not None:
                    if msg.get_type() == "STATUSTEXT":
                        texts.add(msg)
                    else:
                        heard, actual = self._value(msg)
                        if heard != name:
                            continue
                        if ours(actual):
                            return actual
                        other = actual
                    reason = texts.refusal(head)
                    if other is not None and reason is not None:
                        raise ParamRefused(name, value, other, reason)
            if other is not None:
                raise ParamRefused(name, value, other, self._reason(inbox, name, head, texts))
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
        values. On a failure before the commit was applied, the NDI still flies its
        old model; with ``restore_on_failure`` the staged values are also put back, and
        the error's message says how that went. (A commit whose answer never came may
        or may not have been applied: the staged values are then left as they are.)
        A reboot (``gate()``, module docstring) stops it with ParamInterrupted.
        """
        checked = validate_push(values, model)

        def go_on(step: str) -> None:
            why = self._gate()
            if why:
                raise ParamInterrupted(f"{why}, before {step}: {COMMIT} was not written, "
                                       "nothing of this push is flown")

        with self._lock:
            commits_before = self._commit_count(self.read(COMMITS))
            before = {name: self.read(name) for name in checked}
            staged: list[str] = []
            committing = False
            try:
                for name, value in checked.items():
                    go_on(f"staging {name}")
                    staged.append(name)
                    self.set(name, value)
                go_on(f"writing {COMMIT}")
                committing = True
                self.set(COMMIT, 1.0)  # idempotent: a retry cannot commit twice
            except ParamError as exc:
                why = None if isinstance(exc, ParamInterrupted) else self._gate()
                if why:  # the vehicle rebooted while this step waited for it
                    step = COMMIT if committing else f"staging {staged[-1]}"
                    raise ParamInterrupted(
                        f"{why}, during {step} ({exc}): nothing was put back (what was "
                        "staged went with the old boot)") from exc
                # a commit never answered may have been applied: leave what it applied
                unknown = committing and isinstance(exc, ParamTimeout)
                if isinstance(exc, ParamInterrupted):
                    pass  # what was staged went with the old boot: nothing to put back
                elif unknown:
                    exc.args = (f"{exc}; the commit may or may not have been applied: the "
                                "staged values are left as they are",)
                elif restore_on_failure:
                    self._restore({n: before[n] for n in staged}, exc)
                    why = self._gate()
                    if why:  # it rebooted while the values were put back
                        raise ParamInterrupted(f"{why}, after the push failed ({exc})") \
                            from exc
                raise
            after = {name: self.read(name) for name in checked}
            in_effect = self.read(COMMIT)
            commits_after = self._commit_count(self.read(COMMITS))
            wrong = [n for n in checked if not same_at_f32(after[n], checked[n])]
            if wrong:
                raise ParamError(
                    "after the commit the vehicle reads "
                    + ", ".join(f"{n}={after[n]:g} (pushed {checked[n]:g})" for n in wrong)
                )
            if in_effect != 1.0:
                raise ParamError(
                    f"after the commit {COMMIT} reads {in_effect:g}: the values read back "
                    "are staged, not flown (did another station stage values meanwhile?)"
                )
            return PushResult(checked, before, after, commits_before, commits_after)

    @staticmethod
    def _commit_count(value: float) -> int:
        if not math.isfinite(value) or value != round(value) or value < 0:
            raise ParamError(f"{COMMITS} reads {value:g}: not a commit count")
        return int(value)

    def _restore(self, values: dict[str, float], failure: ParamError) -> None:
        """Put staged values back after a failed push (verified sets); what became of
        it is added to ``failure``'s message (and logged), never raised. Stops once
        ``gate()`` says the vehicle rebooted (the values were the old boot's)."""
        problems = []
        for name, value in values.items():
            if why := self._gate():
                problems.append(f"{name} and after: not put back ({why})")
                break
            try:
                self.set(name, value)
            except (ParamError, ValueError) as exc:
                problems.append(f"{name}={value:g}: {exc}")
                log.warning("could not restore staged %s=%g after a failed push: %s",
                            name, value, exc)
        if not values:
            return
        if problems:
            said = f"; staged values NOT all put back ({'; '.join(problems)})"
        else:
            said = f"; the staged values were put back ({len(values)})"
        failure.restored = not problems
        failure.args = (str(failure) + said,)
