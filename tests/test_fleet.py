"""``gcs fleet`` on a small fleet of simulated flights, on a real local Dask cluster.

The logs are the simulated vehicle's flights written as the station records them
(``gcs.sim.logbook.fly_tlog``: NDI, multisine on all axes, known truth), in the layout
``DIR/<vehicle>/<flight>.tlog``: vehicle ``v0`` flies twice healthy, ``v1`` once healthy
and then with motor 2 degraded 30 %, ``v2`` once healthy, and ``v2`` also has a file that
is not a log. The table must hold one row per log and axis with the truth inside the
estimates' bounds, the bad file's error in its own row, the same numbers as ``gcs
estimate --json`` for the same log, and the summary must name v1's motor 2 and nothing
else.
"""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow.csv
import pyarrow.parquet
import pytest

from gcs.cli import main
from gcs.estimator.model import PAPER_TRUTH, plus_model
from gcs.fleet import find_logs, local_cluster, summarize
from gcs.sim.logbook import fly_tlog

DAY_S = 86_400.0
START_S = 1.78e9  # 2026-05-28 20:26:40 UTC
FLIGHT_S = 15.0
MODEL = plus_model()
FLIGHTS = (  # vehicle, day, seed, degraded motor
    ("v0", 0, 1, None), ("v0", 1, 2, None),
    ("v1", 0, 3, None), ("v1", 2, 4, 2),
    ("v2", 1, 5, None),
)


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    root = tmp_path_factory.mktemp("fleet")
    truth = {}
    for vehicle, day, seed, motor in FLIGHTS:
        (root / vehicle).mkdir(exist_ok=True)
        path = root / vehicle / f"flight-{day}.tlog"
        flown = fly_tlog(path, seed=seed, duration_s=FLIGHT_S, degraded_motor=motor,
                         wall_start_s=START_S + day * DAY_S)
        truth[str(path)] = flown.truth
    (root / "v2" / "notes.tlog").write_bytes(b"this is not a telemetry log\n" * 20)
    return root, truth


@pytest.fixture(scope="module")
def scheduler():
    """A real Dask cluster in this process (two worker threads), as --scheduler."""
    from distributed import Client

    with local_cluster(workers=2, processes=False) as cluster, Client(cluster):
        yield cluster.scheduler_address


@pytest.fixture(scope="module")
def table(fleet, scheduler, tmp_path_factory):
    root, _ = fleet
    out = tmp_path_factory.mktemp("out") / "fleet.parquet"
    code = main(["fleet", str(root), "--out", str(out), "--scheduler", scheduler, "--json"])
    assert code == 0
    return out, pyarrow.parquet.read_table(out).to_pylist()


def _truth(model_params, name: str) -> float:
    return model_params.value(MODEL, name)


def test_logs_are_found_with_vehicle_and_date(fleet):
    root, _ = fleet
    logs = find_logs([root])
    assert [(f.vehicle, f.date, f.date_from) for f in logs if f.path.endswith("flight-0.tlog")
            ] == [("v0", "2026-05-28", "tlog"), ("v1", "2026-05-28", "tlog")]
    assert len(logs) == len(FLIGHTS) + 1
    assert {f.vehicle for f in logs} == {"v0", "v1", "v2"}


def test_a_session_folder_is_its_telemetry_alone(tmp_path):
    session = tmp_path / "v7" / "session-1"
    session.mkdir(parents=True)
    for name in ("telemetry.tlog", "estimates.csv"):
        (session / name).write_bytes(b"")
    (tmp_path / "v7" / "flight_2026-03-04.csv").write_bytes(b"")
    logs = find_logs([tmp_path])
    assert [(Path(f.path).name, f.vehicle, f.date_from) for f in logs] == [
        ("flight_2026-03-04.csv", "v7", "name"), ("telemetry.tlog", "v7", "mtime")]
    assert logs[0].date == "2026-03-04"


def test_a_stations_record_folder_is_one_vehicles(tmp_path):
    """``sessions/<stamp>/telemetry.tlog`` (a station's record folder given as DIR):
    every session is DIR's vehicle, as a log directly in DIR is, not a vehicle each."""
    record = tmp_path / "rig-a"
    for stamp in ("20260304-101500", "20260305-090000"):
        (record / stamp).mkdir(parents=True)
        (record / stamp / "telemetry.tlog").write_bytes(b"")
    (record / "loose.csv").write_bytes(b"")
    assert {f.vehicle for f in find_logs([record])} == {"rig-a"}
    assert {f.vehicle for f in find_logs([tmp_path])} == {"rig-a"}  # DIR/<vehicle>/...
    (record / ".campaign" / "incoming").mkdir(parents=True)  # a hidden folder: no flights
    (record / ".campaign" / "incoming" / "upload.csv").write_bytes(b"")
    assert len(find_logs([record])) == 3


def test_one_row_per_log_and_axis_with_the_truth_inside_the_bounds(table, fleet):
    _, truth = fleet
    _, rows = table
    good = [r for r in rows if r["error"] is None]
    assert len(good) == 3 * len(FLIGHTS)
    for r in good:
        assert r["frame"] == "plus" and r["estimator"] == "ftr"
        assert r["duration_s"] == pytest.approx(FLIGHT_S, abs=0.05)
        assert r["samples"] == pytest.approx(FLIGHT_S * 100, abs=2)
        assert r["excitation"] == "found" and r["excitation_fraction"] > 0.9
        if r["axis"] == "yaw":
            continue  # the yaw terms are small and wide; roll and pitch are judged
        assert r["trusted"] and r["verdict"] == "ok", r
        for name in MODEL.axis(r["axis"]).parameters[1:]:  # the motor terms
            true = _truth(truth[r["log"]], name)
            assert abs(r[name] - true) <= 0.08 * abs(true), (r["log"], name, r[name], true)
            assert 0 < r[name + "_2sigma"] < 0.1 * abs(true)


def test_the_degraded_motor_is_estimated_at_its_new_value(table):
    _, rows = table
    degraded = next(r for r in rows if r["vehicle"] == "v1" and r["axis"] == "roll"
                    and r["date"] == "2026-05-30")
    cut = 0.7 * PAPER_TRUTH.value(MODEL, "Br")
    assert degraded["Br"] == pytest.approx(cut, rel=0.08)


def test_a_malformed_log_is_recorded_with_its_error(table):
    _, rows = table
    bad = [r for r in rows if r["error"] is not None]
    assert len(bad) == 1
    assert bad[0]["log"].endswith("notes.tlog") and bad[0]["vehicle"] == "v2"
    assert "LogFormatError" in bad[0]["error"] and bad[0]["axis"] is None


def test_csv_holds_the_same_table(table):
    out, rows = table
    csv_rows = pyarrow.csv.read_csv(out.with_suffix(".csv")).to_pylist()
    assert len(csv_rows) == len(rows)
    assert [r["Br"] for r in csv_rows] == [r["Br"] for r in rows]


def test_rows_are_what_gcs_estimate_prints(table, capsys):
    _, rows = table
    capsys.readouterr()
    log = next(r["log"] for r in rows if r["vehicle"] == "v1" and r["date"] == "2026-05-30")
    assert main(["estimate", log, "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    for r in (r for r in rows if r["log"] == log):
        axis = doc["axes"][r["axis"]]
        assert r["verdict"] == axis["verdict"] and r["status"] == axis["status"]
        for name, p in axis["parameters"].items():
            assert r[name] == p["value"]
            assert r[name + "_2sigma"] == 2 * p["sigma"]


def test_the_summary_names_the_degraded_motor_only(table, capsys):
    out, rows = table
    summary = summarize(rows)
    assert summary.flagged == ("v1",)
    assert {(d.motor, d.reference) for d in summary.drops} == {(2, "history"), (2, "fleet")}
    assert all(d.parameter == "Br" and 0.2 < d.drop_fraction < 0.4 for d in summary.drops)
    assert list(summary.failed) == [r["log"] for r in rows if r["error"] is not None]
    # the table read back gives the same summary as the rows in memory
    assert summarize(pyarrow.parquet.read_table(out).to_pylist()).drops == summary.drops


def test_the_default_local_cluster_runs_the_command(fleet, tmp_path, capsys):
    root, _ = fleet
    out = tmp_path / "v1.parquet"
    capsys.readouterr()
    assert main(["fleet", str(root / "v1"), "--out", str(out), "--workers", "1",
                 "--csv", str(tmp_path / "v1-table.csv")]) == 0
    text = capsys.readouterr().out
    assert "motor 2 (Br" in text and "v1" in text
    rows = pyarrow.parquet.read_table(out).to_pylist()
    assert {r["vehicle"] for r in rows} == {"v1"} and len(rows) == 6
    assert (tmp_path / "v1-table.csv").is_file()


def test_user_errors_exit_2(tmp_path, capsys):
    assert main(["fleet", str(tmp_path), "--out", str(tmp_path / "x.parquet")]) == 2
    assert "no flight logs" in capsys.readouterr().err
    assert main(["fleet", str(tmp_path), "--out", str(tmp_path / "none" / "x.parquet")]) == 2
    assert "no such directory" in capsys.readouterr().err


def test_a_drop_must_exceed_two_sigma_and_the_minimum():
    def row(vehicle, day, br, two_sigma=0.004):
        return {"log": f"{vehicle}-{day}", "vehicle": vehicle, "start_utc": f"2026-01-0{day}",
                "date": f"2026-01-0{day}", "frame": "plus", "axis": "roll", "trusted": True,
                "poorly_determined": "", "error": None, "Br": br, "Br_2sigma": two_sigma,
                "Cr": 0.087, "Cr_2sigma": 0.004}

    fleet = [row(f"v{i}", 1, -0.095 + 0.001 * i) for i in range(5)]
    # 8 % below the fleet: beyond 2 sigma but under the 10 % minimum
    assert summarize([*fleet, row("w", 1, -0.0875)]).flagged == ()
    assert summarize([*fleet, row("w", 1, -0.0875)], min_drop=0.05).flagged == ("w",)
    # 20 % below, but a 2 sigma wider than the drop
    assert summarize([*fleet, row("w", 1, -0.076, two_sigma=0.03)]).flagged == ()
    # an earlier degraded flight, repaired since: the latest log is judged
    assert summarize([*fleet, row("w", 1, -0.066), row("w", 2, -0.095)]).flagged == ()
    # an untrusted row is never judged
    bad = {**row("w", 1, -0.05), "trusted": False}
    assert summarize([*fleet, bad]).flagged == ()


def test_progress_is_reported_per_log_and_a_missing_log_is_an_error_row(fleet, scheduler):
    from distributed import Client

    from gcs.fleet import run_fleet

    root, _ = fleet
    logs = find_logs([root / "v0" / "flight-0.tlog", root / "v0" / "gone.tlog"])
    calls = []
    with Client(scheduler) as client:
        rows = run_fleet(logs, {"axes": "roll"}, client, lambda done, total:
                         calls.append((done, total)))
    assert calls == [(1, 2), (2, 2)]
    by_name = {Path(r["log"]).name: r for r in rows}
    assert len(rows) == 2 and by_name["flight-0.tlog"]["axis"] == "roll"
    assert by_name["gone.tlog"].get("axis") is None
    assert "FileNotFoundError" in by_name["gone.tlog"]["error"]
    assert by_name["gone.tlog"]["date_from"] == "unknown"
