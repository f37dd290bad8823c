"""The station's parameter, command and onboard-mirror clients (gcs.telemetry.params,
.commands, .mirror) against an in-process fake vehicle.

The fake link encodes what a client sends to MAVLink bytes, decodes it as the vehicle
would, and answers from a short-lived thread (as a link's receive thread would) with
real bytes decoded back. Its parameters are the vehicle's real ``ParameterStore``,
built as ``gcs.sim.firmware`` builds it (plus model, paper truth, ``check_model``
as the commit check), so ranges, staging and commit refusals are the real ones. It
can drop replies, answer wrong, stay silent, and reorder STATUSTEXT and PARAM_VALUE.
"""

from __future__ import annotations

import math
import threading
from collections import Counter

import numpy as np
import pytest

from gcs.contract.commands import (
    FAILURE_TYPE_OFF,
    MAV_CMD_INJECT_FAILURE,
    MAV_CMD_REQUEST_MESSAGE,
    MAV_CMD_SET_MESSAGE_INTERVAL,
    MavResult,
    describe_result,
)
from gcs.contract.dialect import (
    STATION_COMPONENT_ID,
    STATION_SYSTEM_ID,
    VEHICLE_COMPONENT_ID,
    VEHICLE_SYSTEM_ID,
    mavlink,
)
from gcs.contract.parameters import (
    COMMIT,
    COMMITS,
    decode_value,
    encode_value,
    is_integer_type,
    model_param_name,
)
from gcs.controller.mixer import check_model
from gcs.estimator.model import PAPER_TRUTH, AxisEstimate, plus_model
from gcs.sim.params import ParameterStore
from gcs.telemetry.commands import CommandClient, CommandTimeout
from gcs.telemetry.mirror import OnboardMirror, RemoteChangeEvent, parse_change
from gcs.telemetry.params import (
    ParamClient,
    ParamError,
    ParamRefused,
    ParamTimeout,
    f32,
    plan_push,
    push_values,
)

MODEL = plus_model()
FAST = 0.2  # s: every wait in this file is bounded by this (or less)


class _Nowhere:
    def write(self, data: bytes) -> None:
        pass


class FakeLink:
    """The link interface (``mav``, ``send``, ``subscribe``, ``vehicle``) with a fake
    vehicle behind it, answering over real MAVLink bytes.

    drop:        Counter of replies to drop, keyed by request type (``"PARAM_SET"``) or
                 by (type, parameter name); the request still takes effect.
    ignore:      request types never answered.
    drop_indices: indices left out of the next PARAM_REQUEST_LIST answer.
    wrong_value: ``{name: value}`` answered to a PARAM_SET instead of applying it.
    after_commit: ``{name: value}`` answered to a PARAM_REQUEST_READ once a commit has
                 landed, instead of the value the store holds.
    statustext_first: send a refusal's STATUSTEXT before (True) or after its PARAM_VALUE.
    command_script: ``{command: [[results of 1st send], [of 2nd], ...]}``; a result
                 may be a (command, result) pair: an ACK of another command.
    chatter:     ``chatter(request)``: messages delivered before the request's answer, as
                 another client's traffic would be (a PARAM_REQUEST_LIST's answers...).
    """

    def __init__(self) -> None:
        self.store = ParameterStore(
            MODEL, PAPER_TRUTH, commit_check=lambda m: check_model(m, "plus"))
        self.mav = mavlink.MAVLink(
            _Nowhere(), srcSystem=STATION_SYSTEM_ID, srcComponent=STATION_COMPONENT_ID)
        self.vehicle = (VEHICLE_SYSTEM_ID, VEHICLE_COMPONENT_ID)
        self._vehicle_mav = mavlink.MAVLink(
            _Nowhere(), srcSystem=VEHICLE_SYSTEM_ID, srcComponent=VEHICLE_COMPONENT_ID)
        self._uplink = mavlink.MAVLink(_Nowhere())
        self._downlink = mavlink.MAVLink(_Nowhere())
        self._lock = threading.Lock()
        self._subscribers: list = []
        self._threads: list[threading.Thread] = []
        self._text_id = 0
        self.sent: list = []
        self.drop: Counter = Counter()
        self.ignore: set[str] = set()
        self.drop_indices: set[int] = set()
        self.wrong_value: dict[str, float] = {}
        self.after_commit: dict[str, float] = {}
        self.statustext_first = False
        self.command_script: dict[int, list[list[int]]] = {}
        self.chatter = None  # request -> messages another client's traffic puts first

    # -- the link interface ----------------------------------------------------------
    def subscribe(self, callback):
        with self._lock:
            self._subscribers.append(callback)

        def unsubscribe() -> None:
            with self._lock:
                self._subscribers.remove(callback)

        return unsubscribe

    def send(self, msg) -> None:
        with self._lock:
            (request,) = self._uplink.parse_buffer(msg.pack(self.mav))
            self.sent.append(request)
        kind = request.get_type()
        before = self.chatter(request) if self.chatter is not None else []
        replies = self._answer(request)
        if before:
            self.emit(before)
        name = getattr(request, "param_id", None)
        if kind in self.ignore or not replies:
            return
        for key in (kind, (kind, name)):
            if self.drop[key] > 0:
                self.drop[key] -= 1
                return
        self.emit(replies)

    # -- the vehicle side --------------------------------------------------------------
    def emit(self, messages) -> None:
        """Deliver vehicle messages to subscribers from another thread."""
        thread = threading.Thread(target=self._deliver, args=(list(messages),), daemon=True)
        with self._lock:
            self._threads.append(thread)
        thread.start()

    def _deliver(self, messages) -> None:
        for out in messages:
            with self._lock:
                decoded = self._downlink.parse_buffer(out.pack(self._vehicle_mav)) or []
                subscribers = list(self._subscribers)
            for msg in decoded:
                for callback in subscribers:
                    callback(msg)

    def join(self) -> None:
        with self._lock:
            threads = list(self._threads)
        for thread in threads:
            thread.join(timeout=1.0)

    @property
    def subscriber_count(self) -> int:
        with self._lock:
            return len(self._subscribers)

    def sent_of(self, kind: str) -> list:
        with self._lock:
            return [m for m in self.sent if m.get_type() == kind]

    def param_value(self, name: str, value: float | None = None):
        """PARAM_VALUE as the vehicle sends it: the contract's type, integers bytewise."""
        names = self.store.names()
        value = self.store.get(name) if value is None else value
        param_type = self.store.specs[name].param_type
        return self._vehicle_mav.param_value_encode(
            name.encode(), encode_value(value, param_type), param_type, len(names),
            names.index(name))

    def statustext(self, text: str, severity: int = mavlink.MAV_SEVERITY_WARNING) -> list:
        """``text`` as STATUSTEXT chunks (MAVLink 2: one id, chunk_seq 0, 1, ...)."""
        data = text.encode()
        if len(data) <= 50:
            return [self._vehicle_mav.statustext_encode(severity, data, 0, 0)]
        self._text_id += 1
        chunks = [data[i:i + 50] for i in range(0, len(data), 50)]
        if len(chunks[-1]) == 50:
            chunks.append(b"")
        return [self._vehicle_mav.statustext_encode(severity, c, self._text_id, seq)
                for seq, c in enumerate(chunks)]

    def _answer(self, request) -> list:
        kind = request.get_type()
        names = self.store.names()
        if kind == "PARAM_REQUEST_LIST":
            dropped, self.drop_indices = self.drop_indices, set()
            return [self.param_value(n) for i, n in enumerate(names) if i not in dropped]
        if kind == "PARAM_REQUEST_READ":
            index = request.param_index
            name = names[index] if 0 <= index < len(names) else request.param_id
            if name not in names:
                return self.statustext(f"PARAM unknown parameter {name!r}")
            if self.store.commits > 0 and name in self.after_commit:
                return [self.param_value(name, self.after_commit[name])]
            return [self.param_value(name)]
        if kind == "PARAM_SET":
            name = request.param_id
            if name in self.wrong_value:
                return [self.param_value(name, self.wrong_value[name])]
            declared = request.param_type
            result = self.store.set(name, decode_value(request.param_value, declared)
                                    if is_integer_type(declared) else request.param_value)
            if math.isnan(result.value):
                return self.statustext(f"PARAM {result.message}")
            value = [self.param_value(name, result.value)]
            if result.accepted:
                return value
            text = self.statustext(f"PARAM {result.message}")
            return text + value if self.statustext_first else value + text
        if kind == "COMMAND_LONG":
            command = request.command
            script = self.command_script.get(command)
            results = script.pop(0) if script else [self._command_result(request)]
            acks = [r if isinstance(r, tuple) else (command, r) for r in results]
            return [self._vehicle_mav.command_ack_encode(
                c, r, 50 if r == MavResult.IN_PROGRESS else 0, 0,
                STATION_SYSTEM_ID, STATION_COMPONENT_ID) for c, r in acks]
        return []

    def _command_result(self, request) -> int:
        if request.command == MAV_CMD_INJECT_FAILURE:
            if int(request.param1) != mavlink.FAILURE_UNIT_SYSTEM_MOTOR:
                return MavResult.UNSUPPORTED
            if self.store.get("SYS_FAILURE_EN") != 1.0:
                return MavResult.DENIED
            return MavResult.ACCEPTED
        if request.command in (MAV_CMD_REQUEST_MESSAGE, MAV_CMD_SET_MESSAGE_INTERVAL):
            return MavResult.ACCEPTED
        return MavResult.UNSUPPORTED


@pytest.fixture
def link():
    fake = FakeLink()
    yield fake
    fake.join()
    assert fake.subscriber_count == 0, "a client left a subscription behind"


@pytest.fixture
def params(link):
    return ParamClient(link, timeout_s=FAST, retries=3, reason_wait_s=0.1)


@pytest.fixture
def commands(link):
    return CommandClient(link, timeout_s=FAST, retries=3)


def committed(store: ParameterStore) -> dict[str, float]:
    return store.committed_model.named(MODEL)


# -- fetch_all / read ----------------------------------------------------------------------
def test_fetch_all_returns_every_parameter_in_index_order(link, params):
    values = params.fetch_all()
    assert list(values) == link.store.names()
    assert values == {n: f32(v) for n, v in link.store.snapshot().items()}
    assert len(link.sent_of("PARAM_REQUEST_READ")) == 0


def test_fetch_all_recovers_dropped_values_by_index(link, params):
    link.drop_indices = {1, 4, 7}
    values = params.fetch_all()
    assert values == {n: f32(v) for n, v in link.store.snapshot().items()}
    reads = link.sent_of("PARAM_REQUEST_READ")
    assert sorted(r.param_index for r in reads) == [1, 4, 7]
    assert all(r.param_id == "" for r in reads)


def test_fetch_all_retries_a_lost_index_read(link, params):
    link.drop_indices = {2}
    link.drop["PARAM_REQUEST_READ"] = 1
    assert len(params.fetch_all()) == len(link.store.names())
    assert [r.param_index for r in link.sent_of("PARAM_REQUEST_READ")] == [2, 2]


def test_fetch_all_names_what_stays_missing(link):
    link.drop_indices = {3, 5}
    link.ignore = {"PARAM_REQUEST_READ"}
    client = ParamClient(link, timeout_s=0.05, retries=2)
    with pytest.raises(ParamError, match=r"2 of \d+ parameters .* indices \[3, 5\]"):
        client.fetch_all()


def test_fetch_all_times_out_when_the_list_is_never_answered(link):
    link.ignore = {"PARAM_REQUEST_LIST"}
    with pytest.raises(ParamTimeout, match="PARAM_REQUEST_LIST after 2 requests"):
        ParamClient(link, timeout_s=0.05, retries=2).fetch_all()
    assert len(link.sent_of("PARAM_REQUEST_LIST")) == 2


def test_read_one_parameter_and_retry(link, params):
    link.drop["PARAM_REQUEST_READ"] = 1
    assert params.read("FAIL_MOT_SCALE") == f32(0.7)
    assert [r.param_index for r in link.sent_of("PARAM_REQUEST_READ")] == [-1, -1]


# -- set -----------------------------------------------------------------------------------
def test_set_accepted_returns_the_confirmed_value(link, params):
    assert params.set("EXC_AMP_RP", 55.5) == 55.5
    assert link.store.get("EXC_AMP_RP") == 55.5
    (sent,) = link.sent_of("PARAM_SET")
    assert (sent.target_system, sent.target_component) == (1, 1)
    assert sent.param_type == mavlink.MAV_PARAM_TYPE_REAL32


def test_set_compares_at_float32_precision(link, params):
    # 0.9995 is not a float32: the vehicle holds (and answers) the nearest float32
    assert params.set("FTR_LAMBDA", 0.9995) == f32(0.9995) != 0.9995


@pytest.mark.parametrize("statustext_first", [True, False])
def test_set_refused_out_of_range_carries_the_vehicle_reason(link, params, statustext_first):
    link.statustext_first = statustext_first
    with pytest.raises(ParamRefused, match=r"refused EXC_AMP_RP=500: .*outside") as info:
        params.set("EXC_AMP_RP", 500.0)
    error = info.value
    assert (error.name, error.requested, error.actual) == ("EXC_AMP_RP", 500.0, 40.0)
    assert "outside [0.0, 200.0]" in error.reason
    assert link.store.get("EXC_AMP_RP") == 40.0
    assert len(link.sent_of("PARAM_SET")) == 1  # a refusal is an answer, not retried


def test_set_answered_with_a_wrong_value_is_refused_without_reason(link, params):
    link.wrong_value = {"EXC_AMP_Y": 61.0}
    with pytest.raises(ParamRefused, match="refused EXC_AMP_Y=70 \\(it holds 61\\)") as info:
        params.set("EXC_AMP_Y", 70.0)
    assert (info.value.actual, info.value.reason) == (61.0, "")


def test_set_is_not_fooled_by_another_clients_traffic(link, params):
    """Another ground station asks for the list, and another's set of the same
    parameter is refused, just before our answer: neither is an answer to our set."""
    def chatter(request):
        if request.get_type() != "PARAM_SET":
            return []
        name = request.param_id
        return ([link.param_value(name)] * 3  # the old value, from a list request
                + link.statustext(f"PARAM {name}=900.0 outside [0.0, 200.0]"))

    link.chatter = chatter
    assert params.set("EXC_AMP_RP", 55.0) == 55.0
    assert params.set("EXC_ENABLE", 1) == 1.0
    assert len(link.sent_of("PARAM_SET")) == 2  # each answered the first time


def test_set_answered_late_among_stale_values_is_retried_not_refused(link):
    """The answer to the first send is lost while stale values keep coming: the set is
    sent again (not refused) and the second answer confirms it."""
    link.drop["PARAM_SET"] = 1
    link.chatter = lambda r: [link.param_value("EXC_PERIOD")] if r.get_type() == (
        "PARAM_SET") else []
    client = ParamClient(link, timeout_s=0.1, retries=3)
    assert client.set("EXC_PERIOD", 12.0) == 12.0
    assert len(link.sent_of("PARAM_SET")) == 2


def test_integer_parameters_travel_with_their_type_bytewise(link, params):
    assert params.set("EXC_AXES", 5) == 5.0
    (sent,) = link.sent_of("PARAM_SET")
    assert sent.param_type == mavlink.MAV_PARAM_TYPE_INT32
    assert np.float32(sent.param_value).view(np.int32) == 5  # the int's bytes
    assert params.read("EXC_AXES") == 5.0
    values = params.fetch_all()
    assert values["EXC_AXES"] == 5.0 and values[COMMITS] == 0.0 and values[COMMIT] == 1.0
    assert params.wire_type("EXC_AXES") == mavlink.MAV_PARAM_TYPE_INT32
    assert params.wire_type("FTR_LAMBDA") == mavlink.MAV_PARAM_TYPE_REAL32


def test_a_fraction_for_an_integer_parameter_is_refused_before_sending(link, params):
    with pytest.raises(ValueError, match="EXC_AXES is an integer parameter: 2.6 is not a "
                                         "whole number"):
        params.set("EXC_AXES", 2.6)
    assert link.sent == []


def test_an_ardupilot_vehicle_casts_its_integers(link):
    """ArduPilot puts an integer in the float field as the number itself (a cast)."""
    link.autopilot = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    client = ParamClient(link, timeout_s=FAST)
    link.store.set("EXC_AXES", 6)
    names = link.store.names()
    cast = link._vehicle_mav.param_value_encode(b"EXC_AXES", 6.0, mavlink.MAV_PARAM_TYPE_INT32,
                                                len(names), names.index("EXC_AXES"))
    link._answer = lambda request: [cast]
    assert client.read("EXC_AXES") == 6.0


def test_set_retries_after_lost_replies(link, params):
    link.drop["PARAM_SET"] = 2
    assert params.set("EXC_PERIOD", 12.0) == 12.0
    assert len(link.sent_of("PARAM_SET")) == 3


def test_set_times_out_after_every_retry(link):
    link.ignore = {"PARAM_SET"}
    client = ParamClient(link, timeout_s=0.05, retries=3)
    with pytest.raises(ParamTimeout, match="no PARAM_VALUE for EXC_PERIOD after 3 sets"):
        client.set("EXC_PERIOD", 12.0)
    assert len(link.sent_of("PARAM_SET")) == 3


def test_set_of_an_unknown_parameter_times_out_with_the_vehicle_reason(link):
    client = ParamClient(link, timeout_s=0.05, retries=2)
    with pytest.raises(ParamTimeout, match="unknown parameter 'NO_SUCH'"):
        client.set("NO_SUCH", 1.0)


@pytest.mark.parametrize("name, value, message", [
    ("EXC_AMP_RP", math.nan, "must be finite as a float32"),
    ("EXC_AMP_RP", math.inf, "must be finite as a float32"),
    ("EXC_AMP_RP", 1e39, "must be finite as a float32"),
    ("EXC_AMP_RP", "40", "must be a real number"),
    ("EXC_AMP_RP", True, "must be a real number"),
    ("A_NAME_TOO_LONG_XX", 1.0, "a parameter name is 1..16 characters"),
    ("", 1.0, "a parameter name is 1..16 characters"),
])
def test_set_refuses_what_the_protocol_cannot_carry_and_sends_nothing(link, params, name,
                                                                      value, message):
    with pytest.raises(ValueError, match=message):
        params.set(name, value)
    assert link.sent == []


# -- the model push ------------------------------------------------------------------------
def test_push_model_lands_all_values_with_one_commit(link, params):
    proposed = push_values(MODEL, PAPER_TRUTH.scaled_effectiveness(0.8))
    result = params.push_model(proposed, model=MODEL)
    assert link.store.commits == 1
    assert (result.commits_before, result.commits_after) == (0, 1)
    pushed = {p: f32(proposed[model_param_name(p)]) for p in MODEL.parameter_names}
    assert committed(link.store) == pushed
    assert dict(result.after) == {n: f32(v) for n, v in proposed.items()}
    rows = {r.name: r for r in result.diff()}
    assert rows["NDI_BR"].before == f32(-0.095)
    assert rows["NDI_BR"].relative_change == pytest.approx(-0.2, rel=1e-6)
    assert rows["NDI_AR"].relative_change == 0.0
    assert len(link.sent_of("PARAM_SET")) == len(proposed) + 1
    with pytest.raises(TypeError, match="does not support item assignment"):
        result.after["NDI_BR"] = 0.0  # read-only record


def test_push_model_refused_by_the_vehicle_leaves_the_flown_model(link, params):
    proposed = push_values(MODEL, PAPER_TRUTH)
    proposed["NDI_BR"] = +0.095  # a motor on the right rolls left: wrong sign
    proposed["NDI_AR"] = -0.5
    with pytest.raises(ParamRefused, match="wrong sign") as info:
        params.push_model(proposed)
    assert info.value.name == COMMIT and info.value.actual == 0.0  # not flown
    assert committed(link.store) == PAPER_TRUTH.named(MODEL)
    assert link.store.commits == 0
    # the refused values do not stay staged for someone else's commit, and it says so
    assert link.store.get("NDI_BR") == f32(-0.095)
    assert link.store.get("NDI_AR") == f32(-0.36)
    assert link.store.get(COMMIT) == 1.0
    assert str(info.value).endswith("; the staged values were put back (11)")
    assert info.value.restored is True


def test_push_model_fails_when_a_value_reads_back_otherwise_after_the_commit(link, params):
    """Staged and committed as asked, but the vehicle then reads NDI_CR back as 0.07:
    the push is not verified, and the error names that parameter (and only that one)."""
    link.after_commit = {"NDI_CR": 0.07}
    with pytest.raises(ParamError, match=r"after the commit the vehicle reads NDI_CR=0\.07 "
                                         r"\(pushed 0\.08\)$") as info:
        params.push_model({"NDI_BR": -0.1, "NDI_CR": 0.08})
    assert type(info.value) is ParamError  # neither a refusal nor a timeout
    assert "NDI_BR" not in str(info.value)
    assert link.store.commits == 1  # the commit landed; the read-back is what failed
    assert len([m for m in link.sent_of("PARAM_SET") if m.param_id == COMMIT]) == 1


def test_push_model_after_a_refused_commit_counts_from_the_vehicle(link, params):
    bad = {"NDI_BR": 0.095}
    with pytest.raises(ParamRefused, match="refused NDI_COMMIT=1: model refused: roll: motor 2"):
        params.push_model(bad)
    assert link.store.commits == 0
    result = params.push_model({"NDI_BR": -0.1})
    assert (result.commits_before, result.commits_after) == (0, 1)
    assert committed(link.store)["Br"] == f32(-0.1)


def test_push_model_of_the_flown_model_changes_nothing_and_is_verified(link, params):
    """Nothing to apply: the commit is answered 1 without committing (the counter stays)
    and the push is verified by the read-back and NDI_COMMIT = 1."""
    result = params.push_model(push_values(MODEL, PAPER_TRUTH), model=MODEL)
    assert (result.commits_before, result.commits_after) == (0, 0)
    assert link.store.commits == 0
    assert dict(result.after) == {n: f32(v) for n, v in push_values(MODEL, PAPER_TRUTH).items()}


def test_push_model_with_a_lost_commit_answer_commits_once(link, params):
    """The commit's answer is lost: the write is sent again, and a second NDI_COMMIT = 1
    applies nothing (the trigger is idempotent)."""
    link.drop[("PARAM_SET", COMMIT)] = 1
    result = params.push_model({"NDI_CR": 0.08})
    assert link.store.commits == 1 and result.commits_after == 1
    assert len([m for m in link.sent_of("PARAM_SET") if m.param_id == COMMIT]) == 2


def test_push_model_refused_with_a_lost_commit_answer_is_still_refused(link, params):
    link.drop[("PARAM_SET", COMMIT)] = 1  # PARAM_VALUE 0 and its STATUSTEXT both lost
    with pytest.raises(ParamRefused, match="refused NDI_COMMIT=1: model refused: pitch"):
        params.push_model({"NDI_BP": 0.075})
    assert link.store.commits == 0
    assert len([m for m in link.sent_of("PARAM_SET") if m.param_id == COMMIT]) == 2


def test_push_model_verifies_the_staged_values_are_flown(link, params):
    """Read back as pushed but NDI_COMMIT reads 0 (someone staged after our commit): the
    values read back are not what the NDI flies, so the push is not verified."""
    link.after_commit = {COMMIT: 0.0}
    with pytest.raises(ParamError, match="NDI_COMMIT reads 0: the values read back are "
                                         "staged, not flown"):
        params.push_model({"NDI_CR": 0.08})
    assert link.store.commits == 1


def test_push_model_refused_while_staging_never_commits(link, params):
    with pytest.raises(ParamRefused, match="NDI_BR=20"):
        params.push_model({"NDI_AR": -0.3, "NDI_BR": 20.0})
    assert not [m for m in link.sent_of("PARAM_SET") if m.param_id == COMMIT]
    assert link.store.commits == 0
    assert link.store.get("NDI_AR") == f32(-0.36)  # restored
    assert link.store.get(COMMIT) == 1.0


def test_a_staged_value_never_answered_puts_the_others_back(link):
    """NDI_CR's sets are never answered: nothing is committed, NDI_AR is put back, and
    the error says NDI_CR could not be (whether its set landed is not known)."""
    original = link._answer
    link._answer = lambda r: [] if (r.get_type() == "PARAM_SET"
                                    and r.param_id == "NDI_CR") else original(r)
    client = ParamClient(link, timeout_s=0.05, retries=2)
    with pytest.raises(ParamTimeout, match="no PARAM_VALUE for NDI_CR") as info:
        client.push_model({"NDI_AR": -0.3, "NDI_CR": 0.08})
    assert link.store.get("NDI_AR") == f32(-0.36)
    assert info.value.restored is False
    assert "staged values NOT all put back (NDI_CR=0.087: no PARAM_VALUE" in str(info.value)
    assert not [m for m in link.sent_of("PARAM_SET") if m.param_id == COMMIT]


def test_a_commit_never_answered_leaves_the_staged_values(link):
    original = link._answer

    def answer(request):
        replies = original(request)  # applied ...
        if request.get_type() == "PARAM_SET" and request.param_id == COMMIT:
            return []  # ... but never answered
        return replies

    link._answer = answer
    client = ParamClient(link, timeout_s=0.05, retries=2)
    with pytest.raises(ParamTimeout, match="may or may not have been applied") as info:
        client.push_model({"NDI_AR": -0.3})
    assert info.value.restored is None
    assert link.store.commits == 1  # it was applied: putting NDI_AR back would be wrong
    assert link.store.get("NDI_AR") == f32(-0.3)


def test_a_failed_restore_is_said_in_the_error(link, params):
    """The staged NDI_AR cannot be put back (the vehicle stops answering its sets): the
    push's error says so, not only a log line."""
    original = link._answer

    def answer(request):
        if (request.get_type() == "PARAM_SET" and request.param_id == "NDI_AR"
                and request.param_value == f32(-0.36)):
            link.store.set("NDI_AR", request.param_value)
            return []  # applied but never answered: the restore cannot verify it
        return original(request)

    link._answer = answer
    client = ParamClient(link, timeout_s=0.05, retries=2)
    with pytest.raises(ParamRefused, match="NDI_BR=20") as info:
        client.push_model({"NDI_AR": -0.3, "NDI_BR": 20.0})
    assert "staged values NOT all put back (NDI_AR=-0.36: no PARAM_VALUE" in str(info.value)
    assert info.value.restored is False


@pytest.mark.parametrize("values, message", [
    ({}, "a model push needs at least one NDI_"),
    ({"NDI_BR": math.nan}, "NDI_BR: value must be finite as a float32"),
    ({"NDI_AR": -0.3, "NDI_BR": math.inf}, "NDI_BR: value must be finite as a float32"),
    ({"NDI_AR": -0.3, "EXC_AMP_RP": 40.0}, "'EXC_AMP_RP' is not a model parameter"),
    ({COMMIT: 1.0}, f"{COMMIT} is written by the push itself"),
    ({"NDI_BR": "-0.1"}, "NDI_BR: value must be a real number"),
    # a gain, not a parameter of the model
    ({"NDI_KP_RP": 50.0}, "'NDI_KP_RP' is not a parameter of the plus model"),
])
def test_push_model_validation_failure_sends_nothing(link, params, values, message):
    with pytest.raises(ValueError, match=message):
        params.push_model(values, model=MODEL)
    with pytest.raises(ValueError, match=message):
        plan_push({}, values, model=MODEL)
    assert link.sent == []


def test_plan_push_shows_the_diff_before_pushing(link, params):
    current = params.fetch_all()
    rows = plan_push(current, {"NDI_BR": -0.0475, "NDI_AR": 0.0, "NDI_BP": -0.075})
    assert [r.name for r in rows] == ["NDI_BR", "NDI_AR", "NDI_BP"]
    assert rows[0].before == f32(-0.095) and rows[0].after == -0.0475
    assert rows[0].relative_change == pytest.approx(-0.5, rel=1e-6)
    assert rows[1].relative_change == pytest.approx(-1.0)
    assert rows[2].relative_change == pytest.approx(0.0, abs=1e-7)
    unknown = plan_push({"NDI_AR": 0.0}, {"NDI_BR": -0.1, "NDI_AR": 0.0})
    assert unknown[0].before is None and unknown[0].relative_change is None
    assert unknown[1].relative_change == 0.0
    assert len(link.sent_of("PARAM_SET")) == 0


# -- commands ------------------------------------------------------------------------------
def test_command_accepted(link, commands):
    assert commands.request_message(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
    (sent,) = link.sent_of("COMMAND_LONG")
    assert (sent.command, sent.confirmation, sent.param1) == (512, 0, 148.0)


def test_inject_failure_denied_until_enabled(link, commands, params):
    result = commands.inject_failure(2)
    assert result is MavResult.DENIED
    assert describe_result(MAV_CMD_INJECT_FAILURE, result) == (
        "DENIED: fault injection is disabled (SYS_FAILURE_EN = 0)")
    params.set("SYS_FAILURE_EN", 1)
    assert commands.inject_failure(2, FAILURE_TYPE_OFF) is MavResult.ACCEPTED
    assert commands.clear_failure() is MavResult.ACCEPTED
    sent = link.sent_of("COMMAND_LONG")
    assert [(m.param1, m.param2, m.param3) for m in sent] == [
        (101.0, 4.0, 2.0), (101.0, 1.0, 2.0), (101.0, 0.0, 0.0)]


def test_command_unsupported(link, commands):
    result = commands.command_long(MAV_CMD_INJECT_FAILURE, 100, 4, 1)  # battery unit
    assert result == MavResult.UNSUPPORTED
    assert describe_result(420, result).startswith("UNSUPPORTED: ")
    assert commands.command_long(31000) is MavResult.UNSUPPORTED


def test_command_times_out_after_counting_confirmations(link):
    link.ignore = {"COMMAND_LONG"}
    client = CommandClient(link, timeout_s=0.05, retries=3)
    with pytest.raises(CommandTimeout, match="MAV_CMD_REQUEST_MESSAGE after 3 sends"):
        client.request_message(148)
    assert [m.confirmation for m in link.sent_of("COMMAND_LONG")] == [0, 1, 2]


def test_command_retry_then_ack(link, commands):
    link.drop["COMMAND_LONG"] = 1
    assert commands.set_message_interval(105, 20_000) is MavResult.ACCEPTED
    sent = link.sent_of("COMMAND_LONG")
    assert [m.confirmation for m in sent] == [0, 1]
    assert (sent[0].command, sent[0].param1, sent[0].param2) == (511, 105.0, 20_000.0)


def test_command_in_progress_keeps_waiting(link, commands):
    link.command_script[MAV_CMD_REQUEST_MESSAGE] = [
        [MavResult.IN_PROGRESS, MavResult.IN_PROGRESS, MavResult.ACCEPTED]]
    assert commands.request_message(148) is MavResult.ACCEPTED
    assert len(link.sent_of("COMMAND_LONG")) == 1


def test_command_in_progress_without_a_final_ack_is_not_resent(link):
    link.command_script[MAV_CMD_REQUEST_MESSAGE] = [[MavResult.IN_PROGRESS]]
    client = CommandClient(link, timeout_s=0.05, retries=3)
    with pytest.raises(CommandTimeout, match=r"in progress \(50%\)"):
        client.request_message(148)
    assert len(link.sent_of("COMMAND_LONG")) == 1


def test_command_ignores_acks_of_other_commands(link, commands):
    # an ACK of 512 (another client's request) comes first: it does not answer 511
    link.command_script[MAV_CMD_SET_MESSAGE_INTERVAL] = [
        [(MAV_CMD_REQUEST_MESSAGE, MavResult.ACCEPTED), MavResult.DENIED]]
    assert commands.set_message_interval(30, -1) is MavResult.DENIED
    assert len(link.sent_of("COMMAND_LONG")) == 1


@pytest.mark.parametrize("call, message", [
    (lambda c: c.inject_failure(5), "motor must be an integer in .*got 5"),
    (lambda c: c.inject_failure(-1), "motor must be an integer in .*got -1"),
    (lambda c: c.inject_failure(True), "motor must be an integer in .*got True"),
    (lambda c: c.inject_failure(1, 9), "failure_type must be an integer in .*got 9"),
    (lambda c: c.request_message(-1), "msg_id must be an integer in 0..16777215, got -1"),
    (lambda c: c.set_message_interval(30, -2), "interval_us must be -1, 0 or a positive"),
    (lambda c: c.command_long(420, *range(8)), "COMMAND_LONG has 7 params, got 8"),
    (lambda c: c.command_long(70000), "command must be an integer in 0..65535, got 70000"),
])
def test_command_validation_sends_nothing(link, commands, call, message):
    with pytest.raises(ValueError, match=message):
        call(commands)
    assert link.sent == []


# -- the onboard mirror --------------------------------------------------------------------
ROLL = {"Ar": -0.36, "Br": -0.095, "Cr": 0.087}
ROLL_SD = {"Ar": 0.01, "Br": 0.002, "Cr": math.inf}
PITCH = {"Ap": -0.3, "Bp": -0.075, "Cp": 0.079}


def publish(mirror, axis, values, sigmas, t_ms, status=0, skip=()):
    for p, v in values.items():
        if p not in skip:
            mirror.add(p, v, t_ms)
    for p, s in sigmas.items():
        if p + ".sd" not in skip:
            mirror.add(p + ".sd", s, t_ms)
    return mirror.add(axis + ".st", status, t_ms)


def named_value_floats(link, axis, values, sigmas, t_ms, status=0):
    enc = link._vehicle_mav.named_value_float_encode
    msgs = [enc(t_ms, p.encode(), v) for p, v in values.items()]
    msgs += [enc(t_ms, (p + ".sd").encode(), s) for p, s in sigmas.items()]
    return msgs + [enc(t_ms, f"{axis}.st".encode(), status)]


def test_mirror_builds_estimates_equal_to_the_values_sent(link):
    mirror = OnboardMirror(MODEL, link)
    got: list = []
    done = threading.Event()
    mirror.subscribe(lambda u: (got.append(u), done.set()))
    link.emit(named_value_floats(link, "roll", ROLL, ROLL_SD, 12_340, status=1))
    assert done.wait(1.0)
    (estimate,) = got
    assert isinstance(estimate, AxisEstimate)
    assert (estimate.axis, estimate.t, estimate.status) == ("roll", 12.34, "warming_up")
    assert estimate.parameters == ("Ar", "Br", "Cr")
    np.testing.assert_array_equal(estimate.values, [f32(v) for v in ROLL.values()])
    np.testing.assert_array_equal(estimate.sigmas, [f32(s) for s in ROLL_SD.values()])
    assert mirror.latest() == {"roll": estimate}
    mirror.detach()


def test_mirror_handles_interleaved_axes():
    mirror = OnboardMirror(MODEL)
    for (rp, rv), (pp, pv) in zip(ROLL.items(), PITCH.items(), strict=True):
        mirror.add(pp, pv, 500)
        mirror.add(rp, rv, 490)
        mirror.add(pp + ".sd", 0.01, 500)
        mirror.add(rp + ".sd", 0.02, 490)
    pitch = mirror.add("pitch.st", 2, 500)
    roll = mirror.add("roll.st", 0, 490)
    assert pitch.status == "unexcited" and pitch.t == 0.5
    assert roll.named() == ROLL and roll.ok
    assert set(mirror.latest()) == {"roll", "pitch"}
    assert mirror.stats.estimates == 2 and mirror.stats.incomplete == 0


def test_mirror_skips_incomplete_sets_and_older_publishes():
    mirror = OnboardMirror(MODEL)
    assert publish(mirror, "roll", ROLL, ROLL_SD, 100, skip=("Br.sd",)) is None
    assert publish(mirror, "pitch", PITCH, ROLL_SD | {}, 100) is None  # roll sigmas: wrong axis
    assert mirror.latest() == {}
    # values of an older publish are never mixed into a newer one
    for p, v in ROLL.items():
        mirror.add(p, v, 200)
    for p, s in ROLL_SD.items():
        mirror.add(p + ".sd", s, 300)
    assert mirror.add("roll.st", 0, 300) is None
    assert publish(mirror, "roll", ROLL, ROLL_SD, 400) is not None
    assert publish(mirror, "roll", ROLL, ROLL_SD, 350) is None  # older than the one held
    assert mirror.latest()["roll"].t == 0.4
    stats = mirror.stats
    # 100 without Br.sd; pitch without sigmas; the 100 (roll sigmas) and 200 sets
    # closed by the 300 one unfinished; 300 itself without values
    assert stats.incomplete == 5 and stats.stale == 1 and stats.estimates == 1


def test_mirror_counts_garbage_and_never_raises():
    mirror = OnboardMirror(MODEL)
    garbage = [
        ("Br", math.nan, 100), ("Br", math.inf, 100), ("Xx", 1.0, 100), ("Br.sd", -0.1, 100),
        ("Br.sd", math.nan, 100), ("roll.st", 7, 100), ("roll.st", 0.5, 100),
        ("tail.st", 0, 100), (None, 1.0, 100), ("Br", "abc", 100), ("Br", True, 100),
        ("Br", 1.0, -5), ("Br", 1.0, "soon"),
    ]
    for name, value, t in garbage:
        assert mirror.add(name, value, t) is None
    assert mirror.add_statustext("CHANGE roll t=abc motor=? change=?") is None
    assert mirror.add_statustext("CHANGE tail t=1.00 motor=? change=?") is None
    assert mirror.add_statustext("CHANGE roll t=1.00 motor=9 change=?") is None
    assert mirror.add_statustext("Armed") is None  # not ours: ignored, not garbage
    mirror.on_message(object())  # not even a message
    assert mirror.stats.garbage == len(garbage) + 4
    assert mirror.latest() == {} and mirror.events == []
    assert publish(mirror, "roll", ROLL, ROLL_SD, 100) is not None  # still working


def test_parse_change():
    event = parse_change("CHANGE pitch t=12.34 motor=3 change=-30%")
    assert event == RemoteChangeEvent("pitch", 12.34, 3, -0.30, event.text)
    unknown = parse_change("CHANGE yaw t=5.00 motor=? change=?")
    assert (unknown.motor, unknown.relative_change) == (None, None)
    assert parse_change("CHANGE pitch t=1 motor=3 change=30") is None
    with pytest.raises(ValueError, match="motor must be 1..4 or None, got 7"):
        RemoteChangeEvent("pitch", 1.0, 7, None, "")


def test_mirror_refines_change_events(link):
    mirror = OnboardMirror(MODEL, link)
    updates: list = []
    two = threading.Event()
    mirror.subscribe(lambda u: (updates.append(u), len(updates) >= 2 and two.set()))
    link.emit(link.statustext("CHANGE pitch t=12.34 motor=? change=?")
              + link.statustext("CHANGE pitch t=12.34 motor=? change=?")  # re-sent unchanged
              + link.statustext("CHANGE pitch t=12.34 motor=3 change=-30%"))
    assert two.wait(1.0)
    link.join()
    assert [u.motor for u in updates] == [None, 3]
    (event,) = mirror.events
    assert (event.axis, event.onset_t, event.motor) == ("pitch", 12.34, 3)
    assert event.relative_change == pytest.approx(-0.30)
    # a refinement that says "?" again keeps what was known; another onset is another event
    mirror.add_statustext("CHANGE pitch t=12.34 motor=? change=-31%")
    mirror.add_statustext("CHANGE roll t=20.00 motor=? change=?")
    first, second = mirror.events
    assert (first.motor, first.relative_change) == (3, pytest.approx(-0.31))
    assert second.axis == "roll"
    mirror.detach()


def test_mirror_survives_a_failing_subscriber():
    mirror = OnboardMirror(MODEL)
    seen: list = []

    def bad(update):
        raise RuntimeError("boom")

    mirror.subscribe(bad)
    unsubscribe = mirror.subscribe(seen.append)
    assert publish(mirror, "roll", ROLL, ROLL_SD, 100) is not None
    assert len(seen) == 1 and mirror.stats.subscriber_errors == 1
    unsubscribe()
    publish(mirror, "roll", ROLL, ROLL_SD, 200)
    assert len(seen) == 1
