"""The vehicle's parameter store (gcs.sim.params): names, ranges, staged NDI model.

Contract (docs/architecture.md §5): every parameter of the MAVLink contract exists with a default
and a range; a refused set leaves the value unchanged and answers with it; the NDI_*
model is staged and lands all-or-nothing on ``NDI_COMMIT = 1``, an idempotent trigger
whose read-back (0 or 1) says whether the staged model is the one flown, with
``NDI_COMMITS`` (read-only) counting the commits applied.
"""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest

from gcs.contract.parameters import COMMIT, COMMITS, model_param_name
from gcs.controller.mixer import check_model
from gcs.estimator.model import PAPER_TRUTH, plus_model
from gcs.sim.params import ParameterStore

MODEL = plus_model()

CONTRACT_DEFAULTS = {
    # docs/architecture.md §5 names the parameters; the defaults are the paper's (A = 40 / 60 us,
    # lambda = 0.999) and the safe ones (fault injection off, no adaptation).
    "EXC_ENABLE": 0.0,
    "EXC_AMP_RP": 40.0,
    "EXC_AMP_Y": 60.0,
    "EXC_AXES": 3.0,
    "EXC_PERIOD": 10.0,
    "FTR_ADAPT": 0.0,
    "FTR_LAMBDA": 0.999,
    "SYS_FAILURE_EN": 0.0,
    "FAIL_MOT_SCALE": 0.7,
    "NDI_COMMIT": 1.0,  # nothing staged: the staged model is the one flown
    "NDI_COMMITS": 0.0,
    "NDI_KP_RP": 64.0,
    "NDI_KD_RP": 14.4,
    "NDI_KP_Y": 4.0,
    "NDI_KD_Y": 3.6,
}


def store(**overrides: float) -> ParameterStore:
    """The store as the firmware builds it: the paper's model, checked by check_model."""
    return ParameterStore(
        MODEL, PAPER_TRUTH, commit_check=lambda m: check_model(m, "plus"), overrides=overrides
    )


def committed_named(s: ParameterStore) -> dict[str, float]:
    return s.committed_model.named(MODEL)


# -- names, defaults, ranges ---------------------------------------------------------


def test_every_contract_parameter_exists_with_its_default():
    """Each name of docs/architecture.md §5 is present and reads its documented default."""
    s = store()
    for name, default in CONTRACT_DEFAULTS.items():
        assert s.get(name) == pytest.approx(default), name


def test_model_parameters_default_to_the_initial_model():
    """NDI_AR .. NDI_BY4 (one per model parameter) read the initial model's values."""
    s = store()
    expected = {
        "NDI_AR": -0.36, "NDI_BR": -0.095, "NDI_CR": 0.087, "NDI_AP": -0.36,
        "NDI_BP": -0.075, "NDI_CP": 0.079, "NDI_AY": -0.30,
        "NDI_BY1": -0.0014, "NDI_BY2": 0.0010, "NDI_BY3": -0.0010, "NDI_BY4": 0.0014,
    }
    assert {n for n in s.names() if n.startswith("NDI_") and n not in CONTRACT_DEFAULTS
            and not n.startswith("NDI_KI")} == set(expected)
    for name, value in expected.items():
        assert s.get(name) == pytest.approx(value, abs=1e-15), name
    assert model_param_name("By3") == "NDI_BY3"


def test_every_spec_is_self_consistent():
    """Every default lies in its own range and has a description (PARAM protocol)."""
    s = store()
    for spec in s.specs.values():
        assert spec.minimum <= spec.default <= spec.maximum, spec.name
        assert spec.description, spec.name
        assert s.get(spec.name) == spec.default


def test_snapshot_is_a_copy():
    """A snapshot holds every parameter and does not alias the store."""
    s = store()
    snap = s.snapshot()
    assert set(snap) == set(s.names())
    snap["EXC_AMP_RP"] = 123.0
    assert s.get("EXC_AMP_RP") == 40.0


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("EXC_AMP_RP", 200.0001),  # max 200
        ("EXC_AMP_RP", -1.0),
        ("FTR_LAMBDA", 0.89),  # min 0.9
        ("FTR_LAMBDA", 1.0001),
        ("FAIL_MOT_SCALE", 1.5),
        ("EXC_AXES", 0.0),  # bitmask 1..7
        ("EXC_AXES", 8.0),
        ("EXC_ENABLE", 1.6),  # refused before rounding, not rounded to 2 and clipped
        ("NDI_BR", 10.5),  # model range +-10
        ("NDI_KP_RP", 0.5),
    ],
)
def test_out_of_range_is_refused_and_the_value_kept(name, value):
    """A set outside [min, max] is refused, answered with (and leaving) the old value."""
    s = store()
    before = s.get(name)
    result = s.set(name, value)
    assert not result.accepted
    assert result.value == before
    assert s.get(name) == before
    assert "outside" in result.message


def test_range_limits_are_inclusive():
    """The limits themselves are accepted."""
    s = store()
    assert s.set("EXC_AMP_RP", 200.0).accepted and s.get("EXC_AMP_RP") == 200.0
    assert s.set("EXC_AMP_RP", 0.0).accepted and s.get("EXC_AMP_RP") == 0.0
    assert s.set("FTR_LAMBDA", 0.9).accepted and s.get("FTR_LAMBDA") == 0.9


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf"), "abc", None])
def test_nan_inf_and_non_numbers_are_refused(bad):
    """NaN (which compares false with everything), inf and non-numbers are refused."""
    s = store()
    result = s.set("EXC_AMP_RP", bad)
    assert not result.accepted
    assert result.value == 40.0 and s.get("EXC_AMP_RP") == 40.0
    result = s.set("NDI_BR", bad)
    assert not result.accepted and s.get("NDI_BR") == -0.095


def test_unknown_name_is_refused_with_nan():
    """An unknown name is refused without creating it; the answer's value is NaN."""
    s = store()
    names = s.names()
    result = s.set("NDI_XX", 1.0)
    assert not result.accepted
    assert math.isnan(result.value)
    assert "unknown" in result.message
    assert s.names() == names
    with pytest.raises(KeyError, match="NDI_XX"):
        s.get("NDI_XX")


@pytest.mark.parametrize(
    ("name", "value"),
    [("EXC_AXES", 2.4), ("EXC_AXES", 2.6), ("EXC_AXES", 6.9), ("EXC_ENABLE", 0.6),
     ("SYS_FAILURE_EN", 0.4), ("NDI_COMMIT", 0.4)],
)
def test_integer_parameters_refuse_a_fraction(name, value):
    """An integer parameter refuses a value that is not whole (rounding it would set
    something nobody asked for), keeps its value and says why."""
    s = store()
    before = s.get(name)
    result = s.set(name, value)
    assert not result.accepted and result.value == before == s.get(name)
    assert result.message == f"{name}={value} is not a whole number (an integer parameter)"


@pytest.mark.parametrize(("name", "value"), [("EXC_AXES", 2.0), ("EXC_AXES", 7),
                                             ("EXC_ENABLE", 1.0), ("FTR_ADAPT", 1)])
def test_integer_parameters_take_whole_numbers(name, value):
    s = store()
    result = s.set(name, value)
    assert result.accepted and result.value == value == s.get(name)


def test_the_commit_counter_is_read_only():
    s = store()
    result = s.set(COMMITS, 3)
    assert not result.accepted and result.value == 0.0
    assert result.message == "NDI_COMMITS=3 is read-only"


def test_real_parameters_are_not_rounded():
    """Non-integer parameters keep their fractional value."""
    s = store()
    assert s.set("EXC_AMP_RP", 37.25).value == 37.25
    assert s.set("FTR_LAMBDA", 0.9985).value == 0.9985


def test_overrides_apply_and_bad_overrides_refuse_construction():
    """Overrides go through the same checks as a PARAM_SET; a bad one is a ValueError."""
    s = store(EXC_AMP_RP=55.0, EXC_AXES=4)
    assert s.get("EXC_AMP_RP") == 55.0 and s.get("EXC_AXES") == 4.0
    with pytest.raises(ValueError, match="EXC_AMP_RP"):
        store(EXC_AMP_RP=500.0)
    with pytest.raises(ValueError, match="whole number"):
        store(EXC_AXES=4.4)
    with pytest.raises(ValueError, match="unknown"):
        store(NOT_A_PARAM=1.0)


# -- staged model and NDI_COMMIT -----------------------------------------------------


def test_model_write_is_staged_not_committed():
    """Writing NDI_BR changes what is read back (and the staged model), not what flies."""
    s = store()
    result = s.set("NDI_BR", -0.080)
    assert result.accepted and result.value == -0.080
    assert s.get("NDI_BR") == -0.080
    assert s.staged_model().value(MODEL, "Br") == -0.080
    assert committed_named(s)["Br"] == -0.095
    assert s.committed_model is not s.staged_model()
    assert s.get(COMMIT) == 0.0  # staged and not flown
    assert s.set("NDI_BR", -0.095).accepted  # staged back to what is flown
    assert s.get(COMMIT) == 1.0


def test_commit_applies_every_staged_value_at_once_and_counts():
    """NDI_COMMIT = 1 applies all staged values together; it then reads 1 (the staged
    model is flown) and NDI_COMMITS counts the commit."""
    s = store()
    new = {"Br": -0.080, "Cr": 0.070, "Bp": -0.060, "Cp": 0.065, "Ar": -0.5}
    for p, v in new.items():
        assert s.set(model_param_name(p), v).accepted
    assert committed_named(s)["Br"] == -0.095  # nothing applied yet
    result = s.set(COMMIT, 1)
    assert result.accepted and result.value == 1.0
    assert (s.get(COMMIT), s.get(COMMITS), s.commits) == (1.0, 1.0, 1)
    committed = committed_named(s)
    for p, v in new.items():
        assert committed[p] == v, p
    # untouched parameters keep their values
    assert committed["By1"] == -0.0014 and committed["Ap"] == -0.36
    # a second commit is counted
    assert s.set("NDI_CR", 0.075).accepted
    assert s.get(COMMIT) == 0.0
    assert s.set(COMMIT, 1.0).value == 1.0
    assert (s.get(COMMIT), s.get(COMMITS)) == (1.0, 2.0)
    assert committed_named(s)["Cr"] == 0.075


def test_a_repeated_commit_commits_once():
    """Writing 1 while it reads 1 (a client's retry, or nothing staged) applies nothing
    and is not counted; the write is still answered 1, as asked."""
    s = store()
    assert s.set(COMMIT, 1).value == 1.0  # nothing staged
    assert s.commits == 0
    s.set("NDI_BR", -0.08)
    for _ in range(3):
        result = s.set(COMMIT, 1)
        assert result.accepted and result.value == 1.0
    assert s.commits == 1 and s.get(COMMITS) == 1.0
    np.testing.assert_array_equal(s.committed_model.effectiveness[0],
                                  s.staged_model().effectiveness[0])


def test_commit_with_an_invalid_model_is_refused_as_a_whole():
    """A staged model that fails check_model (NDI_BR with the wrong sign) is refused as a
    whole: NDI_COMMIT keeps reading 0, the committed model is unchanged, even in the
    terms that were fine (Cr), and the staged values stay readable for the operator to
    fix."""
    s = store()
    s.set("NDI_AR", -0.35)
    assert s.set(COMMIT, 1).value == 1.0  # one good commit first
    before = s.committed_model
    assert s.set("NDI_CR", 0.070).accepted  # a valid change ...
    assert s.set("NDI_BR", +0.095).accepted  # ... and a wrong-sign one (geometry: Br < 0)
    result = s.set(COMMIT, 1)
    assert not result.accepted
    assert result.value == 0.0
    assert result.message.startswith("NDI_COMMIT=1 model refused: ")
    assert "sign" in result.message
    assert s.get(COMMIT) == 0.0 and s.commits == 1
    assert s.committed_model is before
    assert committed_named(s)["Cr"] == 0.087 and committed_named(s)["Br"] == -0.095
    assert s.get("NDI_BR") == 0.095 and s.get("NDI_CR") == 0.070
    # fixed and recommitted: counted
    assert s.set("NDI_BR", -0.090).accepted
    assert s.set(COMMIT, 1).value == 1.0
    assert s.commits == 2
    assert committed_named(s)["Br"] == -0.090 and committed_named(s)["Cr"] == 0.070


def test_too_small_effectiveness_is_refused():
    """A near-zero B (a gain blow-up for the inversion) is refused too."""
    s = store()
    assert s.set("NDI_BP", -0.001).accepted
    assert not s.set(COMMIT, 1).accepted
    assert s.get(COMMIT) == 0.0
    assert committed_named(s)["Bp"] == -0.075


@pytest.mark.parametrize("value", [0.0, -1.0, 0.4])
def test_commit_only_on_one(value):
    """Writing anything but 1 to NDI_COMMIT applies nothing: 0 is what it reads while
    something is staged (accepted, nothing done); -1 and 0.4 are not values it has."""
    s = store()
    s.set("NDI_BR", -0.08)
    result = s.set(COMMIT, value)
    assert result.accepted == (value == 0.0)
    assert committed_named(s)["Br"] == -0.095
    assert s.get(COMMIT) == 0.0 and s.commits == 0


def test_writing_zero_when_nothing_is_staged_is_refused():
    s = store()
    result = s.set(COMMIT, 0)
    assert not result.accepted and result.value == 1.0
    assert "changes nothing" in result.message


def test_without_a_check_everything_in_range_commits():
    """The check is the caller's (the firmware passes check_model); none: no veto."""
    s = ParameterStore(MODEL, PAPER_TRUTH)
    s.set("NDI_BR", 0.095)
    assert s.set(COMMIT, 1).accepted and s.commits == 1
    assert s.committed_model.value(MODEL, "Br") == 0.095


# -- threads -------------------------------------------------------------------------


def test_concurrent_sets_smoke():
    """Two threads writing different parameters many times: no lost write, no
    exception, every value read is one that was written."""
    s = store()
    n = 5000
    errors: list[BaseException] = []
    seen_amp: set[float] = set()

    def writer(name: str, values: np.ndarray) -> None:
        try:
            for v in values:
                assert s.set(name, float(v)).accepted
                if name == "EXC_AMP_RP":
                    seen_amp.add(s.get("EXC_AMP_RP"))
        except BaseException as exc:  # pragma: no cover - reported below
            errors.append(exc)

    amps = np.linspace(0.0, 200.0, n)
    brs = -np.linspace(0.05, 0.12, n)
    threads = [
        threading.Thread(target=writer, args=("EXC_AMP_RP", amps)),
        threading.Thread(target=writer, args=("NDI_BR", brs)),
    ]
    for th in threads:
        th.start()
    for th in threads:
        th.join(timeout=30)
    assert not errors
    assert s.get("EXC_AMP_RP") == amps[-1]
    assert s.get("NDI_BR") == brs[-1]
    assert seen_amp <= set(amps.tolist())
    assert s.set(COMMIT, 1).value == 1.0
    assert s.committed_model.value(MODEL, "Br") == brs[-1]


def test_concurrent_commits_are_counted_once_each():
    """Two threads each staging their own term and committing: a commit applies the
    whole staged model or nothing, is counted once, and in the end what is staged is
    flown (NDI_COMMIT reads 1)."""
    s = store()
    per_thread = 300
    applied = [0, 0]

    def committer(k: int, name: str, values: np.ndarray) -> None:
        for v in values:
            s.set(name, float(v))
            before = s.commits
            if s.set(COMMIT, 1).accepted and s.commits > before:
                applied[k] += 1

    threads = [
        threading.Thread(target=committer, args=(0, "NDI_BR", -np.linspace(0.08, 0.1, 300))),
        threading.Thread(target=committer, args=(1, "NDI_CR", np.linspace(0.08, 0.1, 300))),
    ]
    for th in threads:
        th.start()
    for th in threads:
        th.join(timeout=30)
    assert 0 < s.commits <= 2 * per_thread
    assert s.get(COMMIT) == 1.0 and s.get(COMMITS) == s.commits
    assert committed_named(s)["Br"] == -0.1 and committed_named(s)["Cr"] == 0.1
