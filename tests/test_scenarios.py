"""The paper's three flights (gcs.sim.scenarios) against the simulated truth, their
metric helpers, and the report files (gcs.sim.report).

Targets are docs/architecture.md §7's: B/C within 2 % after 20 s of normal flight; a 30 % motor cut
re-identified within 10 % in 0.5 s without false alarms; learning from half the
model in under 2 s. Each scenario is flown once per module (2-4 s each).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from gcs.sim import scenarios
from gcs.sim.report import jsonable, write_report
from gcs.sim.scenarios import (
    ScenarioResult,
    convergence_time,
    monte_carlo,
    run_failure,
    run_learning,
    run_normal,
    summarize,
)


@pytest.fixture(scope="module")
def normal() -> ScenarioResult:
    return run_normal(seed=0)


@pytest.fixture(scope="module")
def failure_roll() -> ScenarioResult:
    return run_failure(seed=0)


@pytest.fixture(scope="module")
def failure_pitch() -> ScenarioResult:
    return run_failure(seed=1, motor=1)


@pytest.fixture(scope="module")
def learning() -> ScenarioResult:
    return run_learning(seed=0)


# -- normal flight -------------------------------------------------------------------


def test_normal_flight_estimates_near_2_percent_at_20s(normal):
    """Roll/pitch motor terms (Br, Cr, Bp, Cp) near the truth 20 s after estimation
    starts. docs/architecture.md §7 asks for 2 %; with the simulated turbulence one sigma is ~1 % at
    20 s, so 2 % is met by the median seed, not by every seed (bench/scenarios.py
    measures the spread over ten: median 1.4 %, p90 2.0 %, worst 2.5 %). One seed
    here: every term within 2.5 %, three of four within 2 %."""
    errors = normal.metrics["error_at_20s"]
    assert set(errors) == {"Br", "Cr", "Bp", "Cp"}
    assert all(abs(e) < 0.025 for e in errors.values()), errors
    assert sum(abs(e) < 0.02 for e in errors.values()) >= 3, errors
    assert normal.metrics["max_abs_error_at_20s"] == pytest.approx(
        max(abs(e) for e in errors.values()))


def test_normal_flight_has_no_false_alarm(normal):
    """30 s of excited fault-free flight: no change event."""
    assert normal.metrics["false_alarms"] == 0
    assert normal.events == ()


def test_normal_flight_excitation_shows_in_the_attitude(normal):
    """Excited attitude std larger than unexcited on roll and pitch (paper: 7.1 deg vs
    3.3 deg roll); yaw, not excited by default (EXC_AXES = 3), is not made worse by
    more than the coupling."""
    std = normal.metrics["attitude_std_deg"]
    for axis in ("roll", "pitch"):
        assert std["excited"][axis] > 3 * std["unexcited"][axis], std
    assert std["excited"]["yaw"] < 5 * max(std["unexcited"]["yaw"], 0.1), std


def test_normal_flight_bounds_are_mostly_honest(normal):
    """The 2-sigma band holds the truth of the roll/pitch motor terms most of the time
    after 10 s (docs/architecture.md §3 asks ~95 %). One seed's 20 s of estimates from a 10 s window
    are only a few independent draws per term, so the four terms are pooled (>= 90 %)
    and none may fall below 75 %; the spread over seeds is bench/scenarios.py's."""
    coverage = normal.metrics["coverage_2sigma_after_10s"]
    terms = [coverage[p] for p in ("Br", "Cr", "Bp", "Cp")]
    assert np.mean(terms) >= 0.9, coverage
    assert min(terms) >= 0.75, coverage


def test_normal_flight_record_is_consistent(normal):
    """The record holds the flight: ticks at 100 Hz, estimates at 50 Hz, truth equal to
    the paper's model throughout (no fault)."""
    a = normal.record.arrays()
    assert np.allclose(np.diff(a["t"]), 0.01)
    assert np.median(np.diff(a["est_t"])) == pytest.approx(0.02, abs=1e-9)
    j = normal.record.model.parameter_names.index("Br")
    assert np.all(a["truth"][:, j] == -0.095)
    # untrusted estimates are recorded as missing (NaN), never as the held prior; once
    # trusted, every axis stays trusted through a fault-free flight
    trusted = np.isfinite(a["est_values"])
    first = np.argmax(trusted.all(axis=1))
    assert trusted[first:].all() and first < 0.25 * trusted.shape[0]


# -- failure flights -----------------------------------------------------------------


def _check_failure(result: ScenarioResult, motor: int, parameter: str, other: str) -> None:
    m = result.metrics
    assert m["motor"] == motor and m["failed_parameter"] == parameter
    assert m["false_alarms_before_cut"] == 0, result.events
    assert m["detection_delay_s"] is not None and 0 <= m["detection_delay_s"] < 0.3, m
    assert m["isolated_motor"] == motor, m["reported"]
    assert m["convergence_10pct_s"] is not None and m["convergence_10pct_s"] <= 0.5, m
    assert abs(m["error_at_0.5s"]) < 0.10, m
    assert set(m["nominal_undershoot"]) == {other}
    assert m["nominal_undershoot"][other] < 0.10, m["nominal_undershoot"]
    # the truth after the cut is 0.7 x the paper's value
    paper = {"Br": -0.095, "Bp": -0.075}[parameter]
    assert m["new_value"] == pytest.approx(0.7 * paper)
    # and the final estimates are back within 10 % of it and the healthy motor's
    assert all(abs(e) < 0.10 for e in m["final_error"].values()), m["final_error"]


def test_roll_motor_failure(failure_roll):
    """Motor 2 (Br) cut 30 %: detected in < 0.3 s, isolated to motor 2, within 10 % in
    <= 0.5 s, the healthy Cr never dips more than 10 %, no false alarm before."""
    _check_failure(failure_roll, 2, "Br", "Cr")
    assert failure_roll.metrics["axis"] == "roll"


def test_pitch_motor_failure(failure_pitch):
    """Motor 1 (Bp) cut 30 % on seed 1: the same for pitch."""
    _check_failure(failure_pitch, 1, "Bp", "Cp")
    assert failure_pitch.metrics["axis"] == "pitch"


def test_failure_report_text(failure_roll):
    """The reported event names the motor and a ~30 % loss."""
    reported = failure_roll.metrics["reported"]
    assert "motor 2 effectiveness -" in reported, reported
    change = int(reported.rsplit("-", 1)[1].rstrip("%"))
    assert 20 <= change <= 40, reported


# -- learning flight -----------------------------------------------------------------


def test_learning_flight_converges_in_under_2s(learning):
    """From half the model: every roll/pitch B term within 10 % of the truth in < 2 s
    (paper: 3 s), from data of a vehicle ringing in a limit cycle."""
    m = learning.metrics
    note = f"rate oscillation: {m['rate_oscillation_rad_s']}"
    assert m["initial_scale"] == 0.5
    assert m["max_convergence_90_s"] is not None, f"{m['convergence_90_s']}; {note}"
    assert m["max_convergence_90_s"] < 2.0, f"{m['convergence_90_s']}; {note}"
    assert all(abs(e) < 0.10 for e in m["final_error"].values()), f"{m['final_error']}; {note}"


def test_learning_flight_ends_the_oscillation(learning):
    """At 0.5 B the doubled loop gain leaves no gain margin: the NDI rings in a limit
    cycle (~3.7 Hz, motors at both limits), as the paper's vehicle did. Adapting to
    the learned model ends it: the whole rate falls at least 3x on both axes (paper:
    3x, Fig. 9), the ringing above the excitation band far more."""
    osc = learning.metrics["rate_oscillation_rad_s"]
    for axis in ("roll", "pitch"):
        assert osc[axis]["above_excitation"]["before"] > 0.3, osc  # it did ring
        assert osc[axis]["above_excitation"]["reduction"] >= 10.0, osc
        assert osc[axis]["total"]["reduction"] >= 3.0, osc


def test_learning_flight_ndi_adopts_the_estimates(learning):
    """The NDI flies the learned model by the end (within 10 % of the truth): the
    adaptation gate let the estimates through."""
    a = learning.record.arrays()
    names = learning.record.model.parameter_names
    for p in ("Br", "Cr", "Bp", "Cp"):
        j = names.index(p)
        assert a["ndi_values"][0, j] == pytest.approx(0.5 * a["truth"][0, j])
        assert abs(a["ndi_values"][-1, j] / a["truth"][-1, j] - 1) < 0.10, p


# -- convergence_time ----------------------------------------------------------------


def test_convergence_time_settling_series():
    """est = truth (1 + e^-t): inside the 10 % band from t = ln 10 = 2.30 s; on a 0.1 s
    grid the first sample inside is 2.4 s."""
    t = np.round(np.arange(0, 10.0001, 0.1), 10)
    truth = np.full(t.size, 2.0)
    est = truth * (1 + np.exp(-t))
    assert convergence_time(t, est, truth, 0.0) == pytest.approx(2.4)
    assert convergence_time(t, est, truth, 1.0) == pytest.approx(1.4)
    # a start inside the settled part: 0 (the first sample at or after it)
    assert convergence_time(t, est, truth, 5.0) == pytest.approx(0.0)
    # a wider band settles sooner: e^-t <= 0.5 from 0.693, first sample 0.7
    assert convergence_time(t, est, truth, 0.0, band=0.5) == pytest.approx(0.7)


def test_convergence_time_negative_truth_uses_magnitude():
    """Br < 0: the band is 10 % of |truth|."""
    t = np.arange(0, 5.0, 0.5)
    truth = np.full(t.size, -0.095)
    est = np.array([-0.05, -0.07, -0.08, -0.09, -0.096, -0.094, -0.095, -0.095, -0.1, -0.095])
    # -0.08 is 15.8 % off; -0.09 is 5.3 % off and everything after is inside
    assert convergence_time(t, est, truth, 0.0) == pytest.approx(1.5)


def test_convergence_time_never_settles():
    """Never inside, or outside at the end: None."""
    t = np.arange(0, 5.0, 0.1)
    truth = np.ones(t.size)
    assert convergence_time(t, np.full(t.size, 1.5), truth, 0.0) is None
    est = np.ones(t.size)
    est[-1] = 1.2  # leaves the band at the last sample
    assert convergence_time(t, est, truth, 0.0) is None
    assert convergence_time(t, est, truth, 10.0) is None  # no data after the start


def test_convergence_time_leaves_and_reenters():
    """Inside from 1 s, out at 3-3.4 s, back inside from 3.5 s: settled at 3.5 s."""
    t = np.round(np.arange(0, 6.0, 0.1), 10)
    truth = np.ones(t.size)
    est = np.where(t < 1.0, 2.0, 1.05)
    est[(t >= 3.0) & (t < 3.5)] = 0.8
    assert convergence_time(t, est, truth, 0.0) == pytest.approx(3.5)
    assert convergence_time(t, est, truth, 0.5) == pytest.approx(3.0)


def test_convergence_time_moving_truth():
    """The truth may step (a fault): the band follows it."""
    t = np.round(np.arange(0, 4.0, 0.1), 10)
    truth = np.where(t < 2.0, 1.0, 0.7)
    est = np.where(t < 2.3, 1.0, 0.72)
    assert convergence_time(t, est, truth, 2.0) == pytest.approx(0.3)


# -- summarize and monte_carlo -------------------------------------------------------


def test_summarize_hand_made_metrics():
    """Median, 10th/90th percentile, min, max per numeric leaf; None counts as missing
    (never converged); strings and booleans are not numbers; nested keys are dotted."""
    runs = [
        {"delay": 0.1, "conv": {"Br": 0.2}, "motor": 2, "text": "a", "flag": True},
        {"delay": 0.3, "conv": {"Br": None}, "motor": 2, "text": "b", "flag": False},
        {"delay": 0.2, "conv": {"Br": 0.4}, "motor": 2, "text": "c", "flag": True},
        {"delay": 0.5, "conv": {"Br": 0.6}, "motor": 2, "text": "d", "flag": True},
        {"delay": 0.4, "conv": {"Br": None}, "motor": 2, "text": "e", "flag": True},
    ]
    s = summarize(runs)
    assert set(s) == {"delay", "conv.Br", "motor"}
    d = s["delay"]
    assert d["runs"] == 5 and d["missing"] == 0
    assert d["median"] == pytest.approx(0.3)
    assert d["min"] == pytest.approx(0.1) and d["max"] == pytest.approx(0.5)
    assert d["p10"] == pytest.approx(np.percentile([0.1, 0.2, 0.3, 0.4, 0.5], 10))  # 0.14
    assert d["p10"] == pytest.approx(0.14) and d["p90"] == pytest.approx(0.46)
    c = s["conv.Br"]
    assert c["runs"] == 5 and c["missing"] == 2
    assert c["median"] == pytest.approx(0.4) and c["max"] == pytest.approx(0.6)
    assert s["motor"]["median"] == 2.0


def test_summarize_all_missing_and_empty():
    """A leaf that is None in every run has counts only; no runs, no summary."""
    s = summarize([{"x": None}, {"x": None}])
    assert s == {"x": {"runs": 2, "missing": 2}}
    assert summarize([]) == {}


def test_monte_carlo_collects_and_summarizes(monkeypatch):
    """monte_carlo over seeds (in process): one metrics dict per seed, in seed order,
    the progress callback per run, and the summary of them (scenario stubbed: the
    plumbing, not the flight, is under test)."""

    def fake_normal(seed: int = 0, **options) -> ScenarioResult:
        metrics = {"error": 0.01 * seed, "scale": options["scale"],
                   "conv": None if seed == 2 else float(seed)}
        return ScenarioResult("normal", seed, metrics, None, ())  # type: ignore[arg-type]

    monkeypatch.setitem(scenarios.RUNNERS, "normal", fake_normal)
    calls = []
    out = monte_carlo("normal", [0, 1, 2, 3], processes=1,
                      progress=lambda i, n: calls.append((i, n)), scale=3.0)
    assert out["scenario"] == "normal" and out["seeds"] == [0, 1, 2, 3]
    assert [r["error"] for r in out["runs"]] == [0.0, 0.01, 0.02, 0.03]
    assert calls == [(1, 4), (2, 4), (3, 4), (4, 4)]
    assert out["summary"]["error"]["max"] == pytest.approx(0.03)
    assert out["summary"]["scale"]["median"] == 3.0
    assert out["summary"]["conv"]["missing"] == 1
    with pytest.raises(ValueError, match="unknown scenario"):
        scenarios.run("nonsense")


# -- report ----------------------------------------------------------------------------


def _no_nan(text: str) -> dict:
    def refuse(name: str):
        raise AssertionError(f"non-JSON constant {name} in metrics.json")

    return json.loads(text, parse_constant=refuse)


def test_write_report_failure(failure_roll, tmp_path):
    """metrics.json (valid JSON, no NaN/Infinity, the metrics as computed) and the
    paper-style PNGs (parameters of the failed axis, its rate) exist and are real
    pictures, not empty files."""
    out = tmp_path / "failure"
    written = write_report(failure_roll, out)
    names = sorted(p.name for p in written)
    assert names == ["failure_roll_parameters.png", "failure_roll_rate.png", "metrics.json",
                     "telemetry.csv"]
    data = _no_nan((out / "metrics.json").read_text())
    assert data["scenario"] == "failure" and data["seed"] == 0
    assert data["metrics"]["isolated_motor"] == failure_roll.metrics["isolated_motor"]
    assert data["metrics"]["detection_delay_s"] == pytest.approx(
        failure_roll.metrics["detection_delay_s"])
    assert data["events"] == list(failure_roll.events)
    for p in written:
        assert p.exists()
        if p.suffix == ".png":
            head = p.read_bytes()[:8]
            assert head == b"\x89PNG\r\n\x1a\n", p
            assert p.stat().st_size > 20_000, (p, p.stat().st_size)


def test_write_report_normal_metrics_only(normal, tmp_path):
    """figures=False writes metrics.json and the telemetry alone; the numbers
    round-trip."""
    written = write_report(normal, tmp_path, figures=False)
    assert written == [tmp_path / "metrics.json", tmp_path / "telemetry.csv"]
    data = _no_nan(written[0].read_text())
    for p, e in normal.metrics["error_at_20s"].items():
        assert data["metrics"]["error_at_20s"][p] == pytest.approx(e)
    assert data["metrics"]["false_alarms"] == 0


def test_write_report_learning_figures(learning, tmp_path):
    """Learning flight: roll and pitch parameter figures and the pitch rate figure."""
    written = write_report(learning, tmp_path)
    pngs = sorted(p.name for p in written if p.suffix == ".png")
    assert pngs == ["learning_pitch_parameters.png", "learning_pitch_rate.png",
                    "learning_roll_parameters.png"]
    assert all((tmp_path / n).stat().st_size > 20_000 for n in pngs)
    _no_nan((tmp_path / "metrics.json").read_text())


def test_jsonable_turns_numpy_and_non_finite_into_json():
    """numpy scalars become Python numbers, inf/NaN become null, tuples lists, keys
    strings."""
    value = {"a": np.float64(1.5), "b": float("inf"), "c": (np.int64(3), float("nan")),
             1: {"d": -math.inf, "e": None, "f": "text"}}
    out = jsonable(value)
    assert out == {"a": 1.5, "b": None, "c": [3, None], "1": {"d": None, "e": None,
                                                             "f": "text"}}
    assert isinstance(out["a"], float) and isinstance(out["c"][0], int)
    _no_nan(json.dumps(out))


def test_convergence_time_with_dwell_ignores_a_later_excursion():
    """The paper's 90 % convergence: first entry that holds for the dwell; a later
    noisy excursion does not undo it (the settling form does)."""
    t = np.arange(0.0, 10.0, 0.1)
    truth = np.full_like(t, 1.0)
    est = np.where(t < 2.0, 0.5, 1.0)
    est[(t > 6.0) & (t < 6.35)] = 1.3  # a short excursion outside 10 %
    est[(t > 1.0) & (t < 1.25)] = 1.0  # a brief pass through the band: too short
    assert convergence_time(t, est, truth, 0.0, dwell_s=1.0) == pytest.approx(2.0)
    assert convergence_time(t, est, truth, 0.0) == pytest.approx(6.4)
    assert convergence_time(t, np.full_like(t, 0.5), truth, 0.0, dwell_s=1.0) is None


def test_the_flight_telemetry_estimates_offline_like_onboard(normal, tmp_path, capsys):
    """The scenario's telemetry.csv through ``gcs estimate`` (the post-flight path)
    recovers the vehicle's model like the onboard estimator did."""
    import json

    from gcs.cli import main

    write_report(normal, tmp_path, figures=False)
    code = main(["estimate", str(tmp_path / "telemetry.csv"), "--axes", "roll,pitch",
                 "--bins", "0.1:0.1:1.5", "--motor-delay", "0.005", "--motor-lag", "0.03",
                 "--sample-period", "0.01", "--excited", "--json"])
    # (a CSV holds no record of the excitation: the flight had one, and says so)
    assert code == 0
    doc = json.loads(capsys.readouterr().out)
    truth = {"Br": -0.095, "Cr": 0.087, "Bp": -0.075, "Cp": 0.079}
    found = {}
    for axis in doc["axes"].values():
        assert axis["status"] == "ok"
        found.update({p: entry["value"] for p, entry in axis["parameters"].items()})
    for name, value in truth.items():
        assert abs(found[name] / value - 1) < 0.03, (name, found[name])


def test_a_seed_makes_a_run_repeatable():
    """--seed: the same seed gives the same flight, to the last bit of every metric."""
    import json

    from gcs.sim.scenarios import run_learning

    a = run_learning(seed=7, hover_s=2.0, after_s=3.0)
    b = run_learning(seed=7, hover_s=2.0, after_s=3.0)
    c = run_learning(seed=8, hover_s=2.0, after_s=3.0)
    dump = lambda r: json.dumps(jsonable(r.metrics), sort_keys=True)  # noqa: E731
    assert dump(a) == dump(b)
    assert dump(a) != dump(c)
