"""``gcs estimate LOG`` end to end: real CSV files, the real parser, known truth.

The logs are the simulated roll axis of ``axis_data`` (closed loop, noise, gyro bias,
trim, jittered times, 10 % drops) written as the CSV format the command reads. The
command must recover the truth with both estimators, say plainly when an axis is not
to be trusted, write strict JSON and an exact history, and turn every user error into
one line and exit code 2.
"""

from __future__ import annotations

import csv
import io
import json

import numpy as np
import pytest
from axis_data import TRUTH, roll_record

from gcs.cli import main
from gcs.estimate import parse_bins
from gcs.estimator.ftr import default_bins_hz
from gcs.logs import build_log, write_csv_log
from gcs.progress import ProgressBar, progress_bar

ZOH_DELAY = ["--motor-delay", "0.005", "--actuator", "fixed"]  # the known hold (tests/test_ftr.py)


def _write(path, **record_options):
    rec = roll_record(**{"seed": 3, "duration_s": 30.0, **record_options})
    write_csv_log(build_log(rec.t, rec.signals, source="sim"), path)
    return path


@pytest.fixture(scope="module")
def excited(tmp_path_factory):
    return _write(tmp_path_factory.mktemp("logs") / "roll.csv")


@pytest.fixture(scope="module")
def unexcited(tmp_path_factory):
    return _write(tmp_path_factory.mktemp("logs") / "still.csv", excite=False)


def _json(capsys, *argv):
    # the simulated logs were flown with the multisine, which a CSV has no record of
    code = main(["estimate", *map(str, argv), "--json", "--excited"])
    out, err = capsys.readouterr()
    assert code == 0, err
    # The document from its first line: a viser server another test stopped may still
    # say "(viser) Server stopped" from its own thread while this test captures (seen
    # with two workers, where any file may run before this one).
    return json.loads(out[out.index("{\n"):] if "{\n" in out else out)


def _relative_errors(roll):
    params = roll["parameters"]
    return {name: params[name]["value"] / TRUTH[name] - 1 for name in ("Br", "Cr")}


@pytest.mark.parametrize("estimator", ["ftr", "rls"])
def test_recovers_the_truth_within_two_percent(capsys, excited, estimator):
    doc = _json(capsys, excited, "--axes", "roll", "--estimator", estimator, *ZOH_DELAY)
    roll = doc["axes"]["roll"]
    assert roll["status"] == "ok" and roll["trusted"] and roll["warning"] is None
    assert roll["poorly_determined"] == {}  # tight bounds: nothing to flag
    errors = _relative_errors(roll)
    assert all(abs(e) < 0.02 for e in errors.values()), errors
    # The bounds are finite and honest-looking: the truth within 3 sigma.
    for name in ("Br", "Cr"):
        p = roll["parameters"][name]
        assert p["sigma"] is not None and 0 < p["sigma"] < 0.01
        assert abs(p["value"] - TRUTH[name]) < 3 * p["sigma"]
    assert doc["settings"]["estimator"] == estimator
    assert doc["settings"]["actuator"]["delay_s"] == 0.005
    assert doc["settings"]["actuator"]["delay_from"] == "configured"
    assert doc["log"]["samples"] > 2500 and doc["log"]["rejected_rows"] == 0
    assert doc["samples_used"] > 2500
    assert doc["all_ok"] is True


def test_defaults_are_reported(capsys, excited):
    doc = _json(capsys, excited, "--axes", "roll")
    s = doc["settings"]
    assert s["frame"] == "plus" and s["frame_from"] == "default"
    assert s["window_s"] == pytest.approx(10.0, abs=0.01) and s["publish_rate_hz"] == 50.0
    # the same window whatever the rate: lambda per sample from the log's interval
    assert s["forgetting"] == pytest.approx(np.exp(-s["sample_period_s"] / s["window_s"]))
    # the bins where the data show the excitation (the log's multisine: 0.1-1.5 Hz), not
    # the paper's fixed 0.1-1.5 Hz
    bins = np.array(s["bins_hz"])
    assert s["bins_from"] == "identified" and tuple(bins) != default_bins_hz()
    assert 0.1 <= bins[0] <= 0.4 and 1.2 <= bins[-1] <= 3.5
    assert np.allclose(np.diff(bins), np.diff(bins)[0])  # equally spaced: ftr_batch's O(M)
    assert (s["derivative"], s["bias"], s["bounds"]) == ("slope6", "window_mean", "corrected")
    # the nominal period defaults to the log's median interval
    assert s["sample_period_s"] == doc["log"]["median_sample_interval_s"]
    assert s["sample_period_from"] == "log"
    assert any("frame" in n for n in doc["notes"])
    assert abs(doc["log"]["duration_s"] - 30.0) < 0.1


def test_sidpac_preset_reports_eq25_bounds(capsys, excited):
    doc = _json(capsys, excited, "--axes", "roll", "--sidpac")
    s = doc["settings"]
    assert s["sidpac"] is True
    assert (s["bounds"], s["derivative"], s["bias"], s["forgetting"]) == (
        "eq25", "jw", "first_sample", 1.0)
    assert s["window_s"] is None  # infinite window, encoded as null
    assert doc["axes"]["roll"]["status"] == "ok"
    # An explicit option still wins over the preset.
    doc = _json(capsys, excited, "--axes", "roll", "--sidpac", "--bounds", "corrected")
    assert doc["settings"]["bounds"] == "corrected"


def test_csv_history_ends_at_the_json_final_values(capsys, excited, tmp_path):
    history = tmp_path / "history.csv"
    doc = _json(capsys, excited, "--axes", "roll", *ZOH_DELAY, "--csv", history)
    with history.open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == doc["estimates_published"] > 1000
    last = rows[-1]
    # the final estimate is the identification's fit over the excited record; the
    # history is the FTR's with its window, and its last row is the JSON's history_final
    roll = doc["axes"]["roll"]["history_final"]
    assert float(last["t"]) == roll["t"]
    for name, p in roll["parameters"].items():
        assert float(last[name]) == p["value"]
        assert float(last[f"{name}_sigma"]) == p["sigma"]
    assert last["roll_status"] == roll["status"]
    assert float(last["roll_condition"]) == roll["condition"]
    times = [float(r["t"]) for r in rows]
    assert all(b > a for a, b in zip(times, times[1:], strict=False))
    # warming up at the start: unbounded sigmas are written as inf, never NaN
    assert rows[0]["roll_status"] == "warming_up" and rows[0]["Br_sigma"] == "inf"


def test_unexcited_data_is_flagged_even_when_said_excited(capsys, unexcited):
    """A hover held by feedback, which the user says was excited: the feedback fits the
    controller's inverse, which explains little of the data it did not see."""
    doc = _json(capsys, unexcited, "--axes", "roll", *ZOH_DELAY)
    roll = doc["axes"]["roll"]
    assert roll["status"] in ("unexplained", "unexcited", "not_excited")
    assert roll["trusted"] is False and roll["usable"] is False
    assert "not trust" in roll["warning"] and roll["verdict"] in roll["warning"]
    assert doc["all_ok"] is False and "null" in doc["null_means"]
    # The history's window says so too: sigmas unbounded there, written as null.
    last = doc["axes"]["roll"]["history_final"]
    assert last["status"] == "unexcited"
    assert all(p["sigma"] is None for p in last["parameters"].values())
    # The text output says so plainly.
    assert main(["estimate", str(unexcited), "--axes", "roll", "--excited"]) == 0
    out, _ = capsys.readouterr()
    assert f"roll: {roll['status']}" in out
    assert "WARNING: roll: do not trust these numbers" in out
    assert "NOT trustworthy: roll" in out.splitlines()[-1]


def test_rls_flags_unexcited_data_too(capsys, unexcited):
    doc = _json(capsys, unexcited, "--axes", "roll", "--estimator", "rls")
    roll = doc["axes"]["roll"]
    assert roll["status"] == "unexcited"
    assert all(p["sigma"] is None for p in roll["parameters"].values())


def test_text_output_is_a_table_per_axis_and_a_summary(capsys, excited):
    assert main(["estimate", str(excited), *ZOH_DELAY, "--excited"]) == 0
    out, err = capsys.readouterr()
    assert err == ""  # no progress bar when stderr is not a terminal
    for axis in ("roll", "pitch", "yaw"):
        assert f"\n{axis}: " in out
    assert "±2σ" in out and "Br" in out and "By4" in out
    # roll is excited; the pitch and yaw columns of this log are constant.
    assert "roll: ok" in out and "WARNING: pitch" in out and "WARNING: yaw" in out
    last = out.strip().splitlines()[-1]
    assert last.startswith("summary: 1 of 3 axes ok") and "pitch, yaw" in last


def test_x_frame_and_no_drag(capsys, excited):
    doc = _json(capsys, excited, "--frame", "x", "--axes", "roll", "--no-drag")
    assert doc["settings"]["frame_from"] == "option"
    assert list(doc["axes"]["roll"]["parameters"]) == ["Br1", "Br2", "Br3", "Br4"]
    # u1, u3 are constant in this log: the X-frame roll axis cannot be identified.
    assert doc["axes"]["roll"]["status"] == "unexcited"


def test_json_is_strict(capsys, unexcited):
    main(["estimate", str(unexcited), "--json", "--excited"])
    out, _ = capsys.readouterr()

    def refuse(token):
        raise AssertionError(f"non-standard JSON constant {token}")

    json.loads(out, parse_constant=refuse)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["{missing}"], "no such log file"),
        (["{nocol}"], "missing column(s) u4"),
        (["{good}", "--bins", "0.1:x:1.5"], "--bins"),
        (["{good}", "--bins", "1.5:0.04:0.1"], "fmin <= fmax"),
        (["{good}", "--bins", "0,0.5"], "positive"),
        (["{good}", "--lambda", "2"], "--lambda must be in (0.5, 1]"),
        (["{good}", "--axes", "roll,heave"], "--axes"),
        (["{good}", "--publish-rate", "0"], "--publish-rate"),
        (["{good}", "--threads", "0"], "--threads must be a whole number of at least 1"),
        (["{good}", "--motor-delay", "-0.01"], "--motor-delay"),
        (["{good}", "--bins", "0.5,60"], "Nyquist"),
        (["{good}", "--estimator", "rls", "--bins", "0.5,1"], "not for --estimator rls"),
        (["{good}", "--estimator", "rls", "--bias", "first_sample"], "ftr only"),
        (["{good}", "--csv", "{nodir}"], "no such directory"),
        (["{short}"], "too short"),
        (["{binary}"], "not a text CSV log"),
        (["{unsupported}"], "no reader for this file type"),
    ],
)
def test_user_errors_exit_2_with_one_clear_line(capsys, tmp_path, excited, argv, message):
    nocol = tmp_path / "nocol.csv"
    nocol.write_text("t,p,q,r,u1,u2,u3\n0,0,0,0,1500,1500,1500\n")
    short = tmp_path / "short.csv"
    short.write_text("t,p,q,r,u1,u2,u3,u4\n0,0,0,0,1500,1500,1500,1500\n"
                     "0.01,0,0,0,1500,1500,1500,1500\n")
    binary = tmp_path / "binary.csv"
    binary.write_bytes(bytes(range(256)))
    paths = {
        "missing": tmp_path / "nope.csv", "nocol": nocol, "good": excited, "short": short,
        "binary": binary, "nodir": tmp_path / "no" / "h.csv", "unsupported": tmp_path / "a.px4log",
    }
    code = main(["estimate", *(a.format(**paths) for a in argv)])
    out, err = capsys.readouterr()
    assert code == 2
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("gcs estimate: error: ") and message in lines[0]
    assert "Traceback" not in err


def test_bins_syntax():
    assert parse_bins("0.1:0.04:1.5") == default_bins_hz()
    assert parse_bins("0.2, 0.4,0.6") == (0.2, 0.4, 0.6)
    assert parse_bins("0.5:0.5:0.5") == (0.5,)


def test_progress_bar_draws_only_on_a_terminal():
    class Tty(io.StringIO):
        def isatty(self):
            return True

    plain = io.StringIO()
    with progress_bar("work", stream=plain) as progress:
        progress(5, 10)
    assert plain.getvalue() == ""
    tty = Tty()
    with progress_bar("work", stream=tty) as progress:
        progress(5, 10)
        progress(10, 10)
    text = tty.getvalue()
    assert "work [" in text and "100%" in text and text.endswith("\r")  # erased at the end
    clock = iter([0.0, 0.01, 0.02, 5.0])  # construction, then one per call
    bar = ProgressBar("x", io.StringIO(), clock=lambda: next(clock))
    bar(1, 100)  # the first state is drawn
    first = bar.stream.getvalue()
    assert "  1%" in first
    bar(2, 100)  # 10 ms later: throttled
    assert bar.stream.getvalue() == first
    bar(100, 100)  # the final state is always drawn
    assert "100%" in bar.stream.getvalue()


def test_a_faintly_excited_log_is_flagged_poorly_determined(capsys, tmp_path):
    """A 1.5 us multisine: the fit is solvable (status ok) but its 2-sigma bounds are
    wide; the report says which terms are poorly determined instead of an unqualified
    ok, and the summary says it too."""
    path = _write(tmp_path / "faint.csv", amplitude_us=1.5)
    doc = _json(capsys, path, "--axes", "roll", *ZOH_DELAY)
    roll = doc["axes"]["roll"]
    assert roll["status"] == "ok", roll
    poor = roll["poorly_determined"]
    assert poor and all(v is None or v > 0.25 for v in poor.values()), roll  # None: unbounded
    for name, rel in poor.items():
        p = roll["parameters"][name]
        if rel is None:  # unbounded: a damping dropped as unphysical, not estimated
            assert p["sigma"] is None and roll["identification"]["damping"]["unphysical"]
            continue
        assert rel == pytest.approx(2 * p["sigma"] / abs(p["value"]))
    assert main(["estimate", str(path), "--axes", "roll", *ZOH_DELAY, "--excited"]) == 0
    out = capsys.readouterr().out
    assert "note: poorly determined" in out and "poorly determined: roll" in out.splitlines()[-1]
