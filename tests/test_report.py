"""The session report and archive from a recorded folder alone (gcs.server.report):
the whole session in the figures, the flown model from the vehicle's NDI_* answers in
the tlog, operator actions placed on vehicle time, and a killed session's folder."""

from __future__ import annotations

import json
import zipfile

import numpy as np
from dashboard_fakes import MODEL, write_session_folder

from gcs.contract.dialect import mavlink
from gcs.server import report
from gcs.telemetry.tlog import TlogRecorder

START_S = 1_765_000_000.0  # wall clock of vehicle time 0


def _tlog(path, seconds: float = 40.0, push_at_s: float = 25.0) -> None:
    """A vehicle's tlog: HIGHRES_IMU at 10 Hz, its NDI_BR answered at the start and
    again after a push at ``push_at_s`` (vehicle time = wall - START_S)."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    station = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    with TlogRecorder(path) as recorder:
        for k in range(int(seconds * 10)):
            t = k / 10
            msg = mavlink.MAVLink_highres_imu_message(round(t * 1e6), 0, 0, 0, 0.1, 0, 0, 0,
                                                      0, 0, 0, 0, 0, 0, 0b111000, 0)
            msg.pack(mav)
            recorder.record(msg, wall_time_s=START_S + t)
            for at, value in ((0.5, -0.095), (push_at_s, -0.067)):
                if abs(t - at) < 1e-9:
                    answer = mavlink.MAVLink_param_value_message(
                        b"NDI_BR", value, mavlink.MAV_PARAM_TYPE_REAL32, 40, 3)
                    answer.pack(mav)
                    recorder.record(answer, wall_time_s=START_S + t + 0.01)
                    asked = mavlink.MAVLink_param_set_message(
                        1, 1, b"NDI_BR", 9.0, mavlink.MAV_PARAM_TYPE_REAL32)
                    asked.pack(station)  # the station's own packets are in the tlog too
                    recorder.record(asked, wall_time_s=START_S + t + 0.005)


def _session(tmp_path):
    folder = write_session_folder(tmp_path / "20261215-093000")
    _tlog(folder / "telemetry.tlog")
    lines = [json.loads(x) for x in (folder / "events.jsonl").read_text().splitlines()]
    for line in lines:  # the fixture's actions, put at known wall times
        if "operator" in line:
            wall = START_S + (5.0 if line["operator"]["action"] == "excitation" else 20.0)
            line["wall_time_s"] = line["operator"]["wall_time_s"] = wall
    lines.append({"wall_time_s": START_S + 30, "change": {
        "source": "station", "axis": "roll", "onset_t": 21.0, "motor": 2,
        "relative_change": -0.3, "id": 1, "kind": "loss", "text": "roll: motor 2 effectiveness "
        "-30 %", "active": True, "revision": 1, "acknowledged_by": "dashboard:2",
        "detected_wall_s": START_S + 21.1}})
    (folder / "events.jsonl").write_text("".join(json.dumps(x) + "\n" for x in lines))
    return folder


def test_the_tlog_gives_the_clock_and_the_flown_model(tmp_path):
    folder = _session(tmp_path)
    facts = report.scan_tlog(folder / "telemetry.tlog")
    assert len(facts.clock) == 40 and facts.clock[0] == (START_S, 0.0)
    assert facts.vehicle_time(START_S + 12.34) == np.float64(12.34) or \
        abs(facts.vehicle_time(START_S + 12.34) - 12.34) < 1e-6
    assert facts.vehicle_time(START_S - 100) is None
    assert [(n, round(v, 4)) for _, n, v in facts.params] == [("NDI_BR", -0.095),
                                                              ("NDI_BR", -0.067)]
    record = report.read_session(folder)
    x, y = report.flown_steps(record, "Br")
    assert x[0] == record.t[0] and x[-1] == record.t[-1]  # the whole session
    assert list(np.round(y, 4)) == [-0.095, -0.067, -0.067]
    assert abs(x[1] - 25.01) < 0.02  # the push's answer, on vehicle time
    # A tlog cut short by a crash: what is whole is read, the rest ignored.
    data = (folder / "telemetry.tlog").read_bytes()
    (tmp_path / "cut.tlog").write_bytes(data[:len(data) // 2 + 7])
    cut = report.scan_tlog(tmp_path / "cut.tlog")
    assert 15 <= len(cut.clock) <= 21


def test_archive_holds_an_html_report_of_the_whole_session(tmp_path):
    folder = _session(tmp_path)
    path = report.write_archive(folder, tmp_path / "session.zip", MODEL,
                                {"link": "link up, 100 Hz IMU"})
    with zipfile.ZipFile(path) as archive:
        names = set(archive.namelist())
        page = archive.read("report.html").decode()
        markdown = archive.read("report.md").decode()
        figures = {n: archive.read(n) for n in ("roll.png", "pitch.png", "yaw.png",
                                                "estimates.png")}
    assert {"estimates.csv", "events.jsonl", "params_before.json", "params_after.json",
            "settings.json", "telemetry.tlog", "report.html", "report.md"} <= names
    assert all(png.startswith(b"\x89PNG") for png in figures.values())
    for words in ("Flight-test session report: 20261215-093000",
                  "vehicle time</td><td>0.0 to 39.9 s (40 s, 400 estimate rows)",
                  "Final estimates (±2σ) and the model flown",
                  "<td>roll</td><td>Br</td>", "-0.095", "-0.067",  # flown before / after
                  "Change events", "roll: motor 2 effectiveness -30 %",
                  "acknowledged by dashboard:2",
                  "Operator log", "<td>fault</td>", "<td>20</td>",  # its vehicle time
                  "Parameters changed", "<td>NDI_BR</td>",
                  "Settings used", "estimator.forgetting_time_s", "excitation.EXC_AMP_RP",
                  "at export: link", "data:image/png;base64,"):
        assert words in page, words
    assert "## Operator actions" in markdown and "fault" in markdown
    assert page.count("data:image/png;base64,") == 4  # three axes and the overview


def test_a_killed_session_still_gives_a_report(tmp_path):
    folder = write_session_folder(tmp_path / "killed")
    (folder / "params_after.json").unlink()  # never written: the station was killed
    with (folder / "estimates.csv").open("a") as f:
        f.write("40.100,-0.09")  # a last line cut short
    (folder / "settings.json").unlink()
    path = report.write_archive(folder, tmp_path / "killed.zip", MODEL)
    with zipfile.ZipFile(path) as archive:
        page = archive.read("report.html").decode()
    assert "The recording has no settings.json." in page
    assert "0.0 to 39.9 s" in page
    empty = tmp_path / "empty"
    empty.mkdir()
    path = report.write_archive(empty, tmp_path / "empty.zip", MODEL)
    with zipfile.ZipFile(path) as archive:
        assert "No estimates were recorded." in archive.read("report.html").decode()


def test_legends_sit_beside_the_data_and_the_log_keeps_what_sent_nothing(tmp_path,
                                                                        monkeypatch):
    """Issue 20, finding 6: the roll figure's legend hid the fault step, and the
    operator log left out the expired push plans and the wrong tokens."""
    folder = _session(tmp_path)
    with (folder / "events.jsonl").open("a") as f:
        for who, action, message, refusal in (
                ("dashboard:1", "push", "push plan ab12: not confirmed within 10 s, "
                                        "withdrawn; nothing was sent", "unconfirmed"),
                ("rest:loopback", "operator token", "wrong operator token "
                                                    "(POST /api/fault)", "invalid")):
            f.write(json.dumps({"wall_time_s": START_S + 30, "operator": {
                "wall_time_s": START_S + 30, "who": who, "action": action, "request": {},
                "ok": False, "message": message, "refusal": refusal}}) + "\n")
    boxes = []  # (legend, data, figure) extents of every panel with a legend
    real_png = report._png

    def measured(fig):
        png = real_png(fig)  # drawn: the extents are known
        renderer = fig.canvas.get_renderer()
        boxes.extend((ax.get_legend().get_window_extent(renderer),
                      ax.get_window_extent(renderer), fig.bbox)
                     for ax in fig.axes if ax.get_legend() is not None)
        return png

    monkeypatch.setattr(report, "_png", measured)
    path = report.write_archive(folder, tmp_path / "session.zip", MODEL, {})
    page = zipfile.ZipFile(path).read("report.html").decode()
    assert "not confirmed within 10 s" in page and "<td>not confirmed</td>" in page
    assert "wrong operator token (POST /api/fault)" in page and "<td>not sent</td>" in page
    assert len(boxes) >= 3
    for legend, data, figure in boxes:
        assert legend.x0 >= data.x1, "a legend over the data"  # beside it, to the right
        assert legend.x1 <= figure.x1 + 1, "a legend cut off the figure"
