"""A disk that fills, fails or goes away under a recording session: the station flies on
and says so, the link's counters stay the link's, every file stays whole (no cut CSV
row, JSON line or tlog packet), the recording resumes at a record boundary when it
can, the report marks the gap, and a warning comes before the disk is full.

The injected disk (``SmallDisk``) is the real filesystem under ``gcs.storage`` with a
capacity: a write beyond it writes what fits and fails with ENOSPC, as a full disk
does; it can fail every write with EIO or EROFS instead. The tmpfs test at the end
fills a real 3 MB filesystem (root only: ``mount -t tmpfs``) under a flying vehicle.
"""

from __future__ import annotations

import csv
import errno
import json
import os
import re
import shutil
import subprocess
import time
import urllib.request
import zipfile
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from flying import FlyingVehicle, wait_for

from gcs import storage
from gcs.contract.dialect import mavlink, mavutil
from gcs.estimator.model import model_for
from gcs.logs import tlog_packets
from gcs.server import recording, report
from gcs.server.app import create_app, serve, stop
from gcs.server.recording import ESTIMATES, EVENTS, PARAMS_BEFORE, TLOG, SessionRecorder
from gcs.server.session import StationSession
from gcs.server.state import RecordingStatus
from gcs.storage import RecordFile, replace_file
from gcs.telemetry.link import Link
from gcs.telemetry.subscribers import Subscribers
from gcs.telemetry.tlog import TlogRecorder
from gcs.ui.status import LinkAssessor, status_view

COLUMNS = ["station.Br", "station.Br.sd", "onboard.Br", "onboard.Br.sd"]
TOKEN = "disk-full-operator-token-0123456789"


class SmallDisk:
    """``os`` for ``gcs.storage`` with a capacity (module docstring). ``room`` bytes
    may still be written; ``fail`` an errno every write fails with (None: none)."""

    def __init__(self, room: int) -> None:
        self.capacity = room
        self.used = 0
        self.fail: int | None = None

    def __getattr__(self, name):
        return getattr(os, name)

    @property
    def room(self) -> int:
        return max(0, self.capacity - self.used)

    def free(self, n: int) -> None:
        """Room for ``n`` bytes more (another file deleted)."""
        self.capacity += n

    def write(self, fd, data) -> int:
        if self.fail is not None:
            raise OSError(self.fail, os.strerror(self.fail))
        if self.room == 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        n = os.write(fd, bytes(data[:self.room]))  # what fits: a full disk writes part
        self.used += n
        return n

    def fdatasync(self, fd) -> None:
        if self.fail is not None:
            raise OSError(self.fail, os.strerror(self.fail))
        os.fdatasync(fd)

    def ftruncate(self, fd, length: int) -> None:
        before = os.fstat(fd).st_size
        os.ftruncate(fd, length)
        self.used -= max(0, before - length)

    def statvfs(self, path):
        os.statvfs(path)  # FileNotFoundError as the real one
        return SimpleNamespace(f_bavail=self.room, f_frsize=1)


@pytest.fixture
def disk(monkeypatch, quick):
    small = SmallDisk(room=10**9)
    monkeypatch.setattr(storage, "os", small)
    return small


@pytest.fixture
def quick(monkeypatch):
    """The recorder's periods, shortened so the injected-disk tests take seconds (the
    tmpfs test runs with the real ones)."""
    monkeypatch.setattr(recording, "CHECK_PERIOD_S", 0.1)
    monkeypatch.setattr(recording, "RETRY_PERIOD_S", 0.1)
    monkeypatch.setattr(recording, "SYNC_PERIOD_S", 0.3)


class FakeLink:
    """What the recorder needs of a link: subscribe (received) and subscribe_sent,
    delivering through ``Subscribers`` as the link does (its errors counted)."""

    def __init__(self) -> None:
        self.received: Subscribers = Subscribers()
        self.sent: Subscribers = Subscribers()

    def subscribe(self, callback):
        return self.received.subscribe(callback)

    def subscribe_sent(self, callback):
        return self.sent.subscribe(callback)


class Flight:
    """Feeds a recorder as a session does: 10 vehicle packets, 1 estimate row per
    ``step`` and a station packet now and then; vehicle time ``t`` 0.1 s a step."""

    def __init__(self, recorder: SessionRecorder, link: FakeLink) -> None:
        self.recorder, self.link = recorder, link
        self.vehicle = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.station = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.t = 0.0
        self.rows: list[float] = []

    def step(self) -> None:
        self.t = round(self.t + 0.1, 3)
        for k in range(10):
            msg = mavlink.MAVLink_highres_imu_message(
                round((self.t + k / 100) * 1e6), 0, 0, 0, 0.1, 0.2, 0.3, 0, 0, 0, 0, 0, 0,
                0, 0b111000, 0)
            msg.pack(self.vehicle)
            self.link.received.notify(msg)
        if round(self.t * 10) % 10 == 0:
            beat = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS,
                                                     mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3)
            beat.pack(self.station)
            self.link.sent.notify(beat)
        self.recorder.estimates(self.t, {"station.Br": -0.095, "station.Br.sd": 0.003,
                                         "onboard.Br": None})
        self.rows.append(self.t)

    def fly(self, until, timeout_s: float = 10.0, what: str = "the condition") -> None:
        deadline = time.monotonic() + timeout_s
        while not until():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
            self.step()
            time.sleep(0.01)


def _recorder(folder, link, notices, **kwargs) -> SessionRecorder:
    return SessionRecorder(folder, link, COLUMNS, flush_period_s=0.05,
                           notify=notices.append, **kwargs)


def _whole_files(folder: Path) -> tuple[list[list[str]], list[dict], list]:
    """The three files, checked whole: every CSV row full and numeric, every JSON line
    an object, every tlog byte inside a good packet (and pymavlink reads the same)."""
    with (folder / ESTIMATES).open(newline="") as f:
        rows = list(csv.reader(f))
    header, body = rows[0], rows[1:]
    assert header == ["t", *COLUMNS]
    for row in body:
        assert len(row) == len(header), row
        [float(cell) for cell in row if cell]
    assert (folder / ESTIMATES).read_bytes().endswith(b"\n")
    text = (folder / EVENTS).read_text()
    assert text.endswith("\n")
    events = [json.loads(line) for line in text.splitlines()]
    packets, skipped = tlog_packets(folder / TLOG)
    assert skipped == 0
    reader = mavutil.mavlink_connection(str(folder / TLOG), dialect="common")
    try:
        count = 0
        while reader.recv_match() is not None:
            count += 1
    finally:
        reader.close()
    assert count == len(packets)
    return body, events, packets


def _gap(events: list[dict]) -> dict:
    [gap] = [e["recording"]["gap"] for e in events
             if e.get("recording", {}).get("state") == "recording again"]
    return gap


def test_a_full_disk_stops_the_recording_whole_and_it_resumes_at_a_record_boundary(
        tmp_path, disk):
    link, notices = FakeLink(), []
    recorder = _recorder(tmp_path, link, notices, min_free_bytes=0)
    flight = Flight(recorder, link)
    flight.fly(lambda: len(flight.rows) >= 20, what="20 rows")
    recorder.flush()
    disk.capacity = disk.used + 30_000  # about 2 s of this flight
    flight.fly(lambda: not recorder.status.recording, what="the disk to fill")
    status = recorder.status
    # a cut record is taken back: the room it had is free again, less than a flush's
    assert status.reason == "disk full" and status.free_bytes < 5000
    assert re.match(r"not recording: disk full \(\d kB free\) since \d\d:\d\d:\d\d$",
                    status.text)
    assert notices[-1].level == "alarm" and notices[-1].text.startswith("not recording")
    recorder.event({"wall_time_s": time.time(), "operator": {"action": "fault", "ok": True}})
    stopped_at = time.time()
    flight.fly(lambda: time.time() - stopped_at > 1.0, what="a second not recorded")
    assert not recorder.status.recording  # no room yet: it does not try to resume
    disk.free(5_000_000)
    flight.fly(lambda: recorder.status.recording, what="the recording to resume")
    resumed = recorder.status
    assert resumed.gaps == 1 and resumed.not_recorded_s > 1.0
    assert resumed.dropped["estimate rows"] > 5 and resumed.dropped["telemetry packets"] > 50
    assert notices[-1].level == "info" and notices[-1].text.startswith("recording again after")
    flight.fly(lambda: recorder.status.bytes_written > resumed.bytes_written + 20_000,
               what="more recorded after the gap")
    recorder.close()

    body, events, packets = _whole_files(tmp_path)
    gap = _gap(events)
    assert gap["reason"] == "disk full" and gap["seconds"] == pytest.approx(
        resumed.not_recorded_s, abs=0.3)
    assert gap["dropped"]["estimate rows"] == resumed.dropped["estimate rows"]
    recorded = [float(r[0]) for r in body]
    first, last = gap["vehicle_time_s"]
    assert not [t for t in recorded if first <= t <= last]  # the gap is a gap
    assert recorded == sorted(recorded) and len(recorded) + gap["dropped"]["estimate rows"] \
        == len(flight.rows)
    states = [e["recording"]["state"] for e in events if "recording" in e]
    assert states == ["not recording", "recording again"]
    held = [e for e in events if "operator" in e]
    assert held and held[0]["wall_time_s"] > gap["from_wall_s"]  # kept, not lost
    # both directions in the tlog, and a hole where the disk was full
    stamps = [s for s, _ in packets]
    assert max(b - a for a, b in zip(stamps, stamps[1:], strict=False)) > 1.0
    assert {p[5] for _, p in packets} == {1, 255}
    assert recorder.tlog.stats.dropped == gap["dropped"]["telemetry packets"]
    # the link's counters are the link's
    assert link.received.errors == 0 and link.sent.errors == 0

    record = report.read_session(tmp_path)
    [read] = record.gaps
    text = report.gap_text(read)
    assert text.startswith("not recorded ") and ", disk full" in text
    assert f"{read['seconds']:.1f} s, disk full" in text  # a gap under 10 s: tenths
    [(lo, hi)] = report.gap_spans(record)
    assert lo < first and hi > last
    # the figures: no curve drawn across the gap (a break inside it), the gap shaded
    _, times, column = report.plotted_rows(record)
    br = column(record.columns["station.Br"])
    breaks = np.flatnonzero(np.isnan(br))
    assert breaks.size == 1 and lo < times[breaks[0]] < hi
    html = report.report_html(record, model_for("plus"))
    assert text in html and "grey bands: not recorded" in html
    assert f"- {text}" in report.report_markdown(tmp_path, model_for("plus"), record=record)


@pytest.mark.parametrize("code, reason", [(errno.EIO, "I/O error"),
                                          (errno.EROFS, "read-only file system")])
def test_any_write_error_stops_and_resumes_the_recording(tmp_path, disk, code, reason):
    link, notices = FakeLink(), []
    recorder = _recorder(tmp_path, link, notices, min_free_bytes=0)
    flight = Flight(recorder, link)
    flight.fly(lambda: len(flight.rows) >= 10, what="10 rows")
    disk.fail = code
    flight.fly(lambda: not recorder.status.recording, what="the error to be seen")
    assert recorder.status.reason == reason
    assert recorder.status.text.startswith(f"not recording: {reason}")
    flight.fly(lambda: time.time() - recorder.status.since_wall_s > 0.5, what="a gap")
    disk.fail = None
    flight.fly(lambda: recorder.status.recording, what="the recording to resume")
    flight.fly(lambda: len(flight.rows) >= 60, what="60 rows")
    recorder.close()
    _, events, _ = _whole_files(tmp_path)
    assert _gap(events)["reason"] == reason
    assert [n.level for n in notices] == ["alarm", "info"]


def test_the_documents_wait_for_the_disk_and_are_never_cut(tmp_path, disk):
    link, notices = FakeLink(), []
    recorder = _recorder(tmp_path, link, notices, min_free_bytes=0)
    recorder.params(PARAMS_BEFORE, {"NDI_BR": -0.095})
    recorder.flush()
    disk.capacity = disk.used + 40  # less than the new document
    recorder.params(PARAMS_BEFORE, {f"NDI_P{k}": float(k) for k in range(50)})
    recorder.flush()
    assert not recorder.status.recording
    assert json.loads((tmp_path / PARAMS_BEFORE).read_text()) == {"NDI_BR": -0.095}
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary left
    disk.free(10**6)
    wait_for(lambda: recorder.status.recording, 5.0, "the recording to resume")
    recorder.close()
    assert len(json.loads((tmp_path / PARAMS_BEFORE).read_text())) == 50


def test_a_removed_folder_is_noticed_and_recorded_again(tmp_path, quick):
    folder = tmp_path / "session"
    link, notices = FakeLink(), []
    recorder = _recorder(folder, link, notices, min_free_bytes=0)
    flight = Flight(recorder, link)
    flight.fly(lambda: len(flight.rows) >= 10, what="10 rows")
    recorder.flush()
    shutil.rmtree(folder)  # writes into the removed files would succeed, and be lost
    flight.fly(lambda: recorder.status.gaps == 1, what="the folder to be made again")
    flight.fly(lambda: len(flight.rows) >= 40, what="40 rows")
    recorder.close()
    body, events, _ = _whole_files(folder)
    gap = _gap(events)
    assert gap["reason"] == "file or folder removed"
    assert set(gap["files_restarted"]) == {TLOG, EVENTS, ESTIMATES}
    assert body and float(body[0][0]) > 1.0  # the new files begin after the gap
    assert notices[0].level == "alarm" and "removed" in notices[-1].text


def test_a_warning_before_the_disk_is_full(tmp_path, disk):
    link, notices = FakeLink(), []
    recorder = _recorder(tmp_path, link, notices, min_free_bytes=10**8)
    flight = Flight(recorder, link)
    disk.capacity = disk.used + 5 * 10**7  # 50 MB free: under the 100 MB threshold
    flight.fly(lambda: recorder.status.warning is not None, what="the warning")
    assert recorder.status.recording and recorder.status.level == "warn"
    assert notices[0].level == "warn" and notices[0].text.startswith("disk low: 50.0 MB free")
    flight.fly(lambda: "left at" in (recorder.status.warning or ""), timeout_s=15.0,
               what="the time left at the write rate")
    assert recorder.status.time_left_s > 0 and recorder.status.write_rate_bytes_s > 0
    recorder.close()
    low = [e["recording"] for e in _whole_files(tmp_path)[1]
           if e.get("recording", {}).get("state") == "disk low"]
    assert low and low[0]["free_bytes"] <= 5 * 10**7


def test_minutes_from_full_warns_under_any_threshold(tmp_path, disk, monkeypatch):
    monkeypatch.setattr(recording, "WARN_TIME_LEFT_S", 3600.0)
    link, notices = FakeLink(), []
    recorder = _recorder(tmp_path, link, notices, min_free_bytes=0)
    flight = Flight(recorder, link)
    disk.capacity = disk.used + 3 * 10**7  # hours at a few kB/s: under the hour
    flight.fly(lambda: recorder.status.warning is not None, timeout_s=15.0, what="a warning")
    assert "of recording left at" in recorder.status.warning
    recorder.close()


def test_a_standalone_tlog_recorder_drops_and_counts_what_the_disk_refuses(tmp_path, disk):
    vehicle = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    path = tmp_path / "alone.tlog"
    recorder = TlogRecorder(path, flush_interval_s=1e-6)
    disk.capacity = disk.used + 1000
    for k in range(100):
        msg = mavlink.MAVLink_highres_imu_message(k, 0, 0, 0, 0.1, 0.2, 0.3, 0, 0, 0, 0, 0,
                                                  0, 0, 0b111000, 0)
        msg.pack(vehicle)
        recorder.record(msg)  # never raises
    recorder.close()
    stats = recorder.stats
    assert stats.write_errors > 0 and stats.records + stats.dropped == 100
    packets, skipped = tlog_packets(path)
    assert skipped == 0 and len(packets) == stats.records
    assert path.stat().st_size == stats.bytes_written


def test_record_files_cut_back_to_their_last_whole_record(tmp_path, disk):
    f = RecordFile(tmp_path / "rows.csv")
    f.append(b"1,2\n")
    disk.capacity = disk.used + 3
    with pytest.raises(OSError) as err:
        f.append(b"3,4,5\n")
    assert err.value.errno == errno.ENOSPC and storage.failure_reason(err.value) == "disk full"
    assert (tmp_path / "rows.csv").read_bytes() == b"1,2\n"
    disk.free(100)
    f.append(b"6,7\n")
    assert (tmp_path / "rows.csv").read_bytes() == b"1,2\n6,7\n"
    (tmp_path / "rows.csv").unlink()
    with pytest.raises(OSError, match="removed"):
        f.check()
    assert f.open() is True  # a new, empty file where it was
    f.close()
    (tmp_path / "doc.json").write_text('{"a": 1}')
    disk.capacity = disk.used + 2
    with pytest.raises(OSError):
        replace_file(tmp_path / "doc.json", b'{"a": 2, "b": 3}')
    assert (tmp_path / "doc.json").read_text() == '{"a": 1}'
    assert sorted(p.name for p in tmp_path.iterdir()) == ["doc.json", "rows.csv"]  # no .tmp


def test_the_strip_and_rest_say_not_recording(tmp_path):
    from dashboard_fakes import make_snapshot

    from gcs.server.app import snapshot_json

    now = time.time()
    status = RecordingStatus(str(tmp_path), recording=False, reason="disk full",
                             error="telemetry.tlog: No space left on device",
                             since_wall_s=now - 10, free_bytes=0)
    snap = make_snapshot(wall_time_s=now, recording=str(tmp_path))
    snap = type(snap)(**{**snap.__dict__, "recording_status": status,
                         "problems": (status.text,)})
    view = status_view(snap, LinkAssessor().assess(snap.link, now), now)
    assert "NOT RECORDING: disk full (0 kB free)" in view.html
    assert view.banner.level == "warn" and view.banner.text.startswith("NOT RECORDING")
    doc = snapshot_json(snap)
    assert doc["recording_status"]["text"].startswith("not recording: disk full (0 kB free)")
    assert doc["recording_status"]["level"] == "alarm" and doc["health"] == "degraded"


# -- a real filesystem that fills under a flying vehicle (root) ---------------------------
def _mount_tmpfs(folder: Path, size: str) -> None:
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root (mount -t tmpfs)")
    folder.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(folder)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f"mount -t tmpfs is not permitted here: {done.stderr.strip()}")


def _get(url: str) -> dict:
    with urllib.request.urlopen(url, timeout=5) as answer:
        return json.load(answer)


def test_a_3_mb_disk_fills_under_a_flight_and_the_recording_comes_back(tmp_path):
    disk_dir = tmp_path / "disk"
    _mount_tmpfs(disk_dir, "3m")
    try:
        filler = disk_dir / "filler"
        filler.write_bytes(b"\0" * 2_750_000)  # the rest fills in seconds of a 4x flight
        folder = disk_dir / "session"
        with FlyingVehicle(speed=4.0, seed=3, max_wall_s=60.0) as flying:
            link = Link(flying.station_connection).start()
            session = StationSession(link, record_dir=folder, record_min_free_mb=1.0).start()
            notices: list = []
            session.subscribe_notices(notices.append)
            server = serve(create_app(session, TOKEN), "127.0.0.1", 0)
            port = server[0].servers[0].sockets[0].getsockname()[1]
            api = f"http://127.0.0.1:{port}/api"
            try:
                wait_for(lambda: session.snapshot().recording_status.warning is not None,
                         10.0, "the low-disk warning")
                assert _get(f"{api}/health")["recording"]["text"].startswith("disk low:")
                started = time.monotonic()
                wait_for(lambda: not session.snapshot().recording_status.recording, 30.0,
                         "the disk to fill")
                filled_s = time.monotonic() - started
                health = _get(f"{api}/health")
                assert health["recording"]["text"].startswith("not recording: disk full (")
                assert any(p.startswith("not recording: disk full") for p in health["problems"])
                snap = session.snapshot()
                view = status_view(snap, LinkAssessor().assess(snap.link, time.time()),
                                   time.time())
                assert "NOT RECORDING: disk full" in view.html
                assert snap.link.connected and snap.link.callback_errors == 0
                assert snap.link.io_errors == 0
                time.sleep(1.5)  # flying on, not recorded
                filler.unlink()
                freed = time.monotonic()
                wait_for(lambda: session.snapshot().recording_status.recording, 10.0,
                         "the recording to resume")
                resumed_s = time.monotonic() - freed
                time.sleep(1.0)
                assert session.snapshot().link.callback_errors == 0
                archive = Path(session.export(tmp_path / "session.zip"))
            finally:
                stop(*server)
                session.stop()
                link.stop()
        body, events, packets = _whole_files_of_a_session(folder)
        gap = _gap(events)
        assert gap["reason"] == "disk full" and gap["seconds"] > 1.5
        with zipfile.ZipFile(archive) as z:
            html = z.read("report.html").decode()
        assert report.gap_text(gap) in html
        assert [n.level for n in notices if n.source == "recording"][:3] == [
            "warn", "alarm", "info"]
        print(f"filled in {filled_s:.1f} s, recording again {resumed_s:.1f} s after the "
              f"space was freed; report: {report.gap_text(gap)}")
    finally:
        subprocess.run(["umount", str(disk_dir)], check=False)


def _whole_files_of_a_session(folder: Path):
    """As ``_whole_files``, for the session's own columns."""
    with (folder / ESTIMATES).open(newline="") as f:
        rows = list(csv.reader(f))
    for row in rows[1:]:
        assert len(row) == len(rows[0]), row
        [float(cell) for cell in row if cell]
    events = [json.loads(line) for line in (folder / EVENTS).read_text().splitlines()]
    packets, skipped = tlog_packets(folder / TLOG)
    assert skipped == 0
    return rows[1:], events, packets


def test_an_archive_that_does_not_fit_leaves_nothing_and_says_why(tmp_path):
    disk_dir = tmp_path / "small"
    _mount_tmpfs(disk_dir, "64k")
    try:
        from dashboard_fakes import MODEL, write_session_folder

        folder = write_session_folder(tmp_path / "20261215-093000")
        with pytest.raises(OSError, match=r"cannot write the archive .*: disk full \("):
            report.write_archive(folder, disk_dir / "session.zip", MODEL)
        assert list(disk_dir.iterdir()) == []
    finally:
        subprocess.run(["umount", str(disk_dir)], check=False)


def test_the_stamps_of_both_directions_are_one_clock(tmp_path, quick):
    """The station's packets are stamped as they go out, on the same wall clock as the
    vehicle's as they arrive (one file, in order)."""
    link, notices = FakeLink(), []
    recorder = _recorder(tmp_path, link, notices)
    flight = Flight(recorder, link)
    flight.fly(lambda: len(flight.rows) >= 25, what="25 rows")
    recorder.close()
    packets, _ = tlog_packets(tmp_path / TLOG)
    stamps = [s for s, _ in packets]
    assert stamps == sorted(stamps)


def test_a_read_only_disk_at_the_start_is_a_clear_error(tmp_path):
    """(A remount read-only under open files is refused by Linux unless the kernel forces
    it on errors; the injected EROFS above stands for that.)"""
    disk_dir = tmp_path / "disk"
    _mount_tmpfs(disk_dir, "1m")
    try:
        subprocess.run(["mount", "-o", "remount,ro", str(disk_dir)], check=True)
        with pytest.raises(OSError, match=r"cannot record in .*: read-only file system \("):
            SessionRecorder(disk_dir / "session", FakeLink(), COLUMNS)
    finally:
        subprocess.run(["umount", str(disk_dir)], check=False)


def test_a_standalone_recorder_written_at_once_loses_nothing(tmp_path):
    """Its buffer is written every megabyte whatever the interval (bench/readers.py
    writes an hour's log with the clock stopped)."""
    vehicle = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    path = tmp_path / "hour.tlog"
    with TlogRecorder(path, flush_interval_s=3600.0, clock=lambda: 0.0,
                      max_pending_bytes=2 * 1024 * 1024) as recorder:
        for k in range(40_000):  # 3 MB of records
            msg = mavlink.MAVLink_highres_imu_message(k, 0, 0, 0, 0.1, 0.2, 0.3, 0, 0, 0, 0,
                                                      0, 0, 0, 0b111000, 0)
            msg.pack(vehicle)
            recorder.record(msg, 1.0)
    assert recorder.stats.dropped == 0 and recorder.stats.records == 40_000
    assert len(tlog_packets(path)[0]) == 40_000
