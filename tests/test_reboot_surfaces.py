"""A reboot, and a pushed model replaced, on the surfaces an operator reads: the status
strip (gcs.ui.status), a dashboard tab's notification (gcs.ui.dashboard), the report
(gcs.server.report) and a test card interrupted by it (gcs.card.runner). Pure: made-up
snapshots and folders, no sockets."""

from __future__ import annotations

import json
import time
from dataclasses import replace
from types import SimpleNamespace

from dashboard_fakes import MODEL, make_snapshot, write_session_folder

from gcs.card.card import load_card
from gcs.card.runner import CardRun
from gcs.server import report
from gcs.server.state import Notice, PushedModel, RebootStatus, VehicleStatus
from gcs.ui.dashboard import ClientView
from gcs.ui.status import LinkAssessor, status_view

NOW = 1_765_000_000.0
REBOOT = RebootStatus(1, NOW - 5.0, "time since boot went back from 812.4 s to 0.0 s "
                      "(HIGHRES_IMU) after 2.3 s of silence", 812.4, 0.0,
                      lost=("the fault injected on motor 2 (a reboot clears it; not "
                            "confirmed since)",))


def _strip(snap, now: float = NOW):
    return status_view(snap, LinkAssessor().assess(snap.link, snap.wall_time_s), now)


def test_the_strip_says_the_reboot_and_shows_nothing_it_does_not_know():
    unknown = VehicleStatus(armed=True, mode="STABILIZE", reboot=REBOOT, boots=1)
    view = _strip(make_snapshot(vehicle=unknown, params={}, wall_time_s=NOW))
    assert "REBOOTED" in view.html and "RE-READING" in view.html
    assert 'class="gcs-chip gcs-alarm"' in view.html.split("REBOOT</span>")[0][-700:]
    assert view.banner is not None and view.banner.level == "warn"
    assert view.banner.text.startswith("VEHICLE REBOOTED at ")
    assert "unknown until then" in view.banner.text
    assert "812.4 s to 0.0 s" in view.html and "motor 2" in view.html  # the chip's tooltip
    excitation = view.html.split("EXCITATION", 1)[1][:400]
    assert ">?<" in excitation  # not the value from before the reboot
    reread = replace(REBOOT, rereading=False, reread_wall_s=NOW - 4.0,
                     changed={"EXC_ENABLE": (1.0, 0.0)})
    after = _strip(make_snapshot(vehicle=replace(unknown, reboot=reread, excitation=False),
                                 wall_time_s=NOW))
    assert after.banner is None and "RE-READING" not in after.html
    chip = after.html.split("REBOOT", 1)[1][:300]
    assert "gcs-warn" in after.html and "now differs: EXC_ENABLE" in after.html, chip
    later = _strip(make_snapshot(vehicle=replace(unknown, reboot=reread), wall_time_s=NOW),
                   now=NOW + 120.0)
    assert "REBOOTED" in later.html  # still said, in grey


def test_the_strip_shows_the_pushed_model_and_its_replacement():
    flown = PushedModel("3fa2c1", "station", "rest:alice@127.0.0.1", NOW - 60.0,
                        {"NDI_BR": -0.09}, 1)
    view = _strip(make_snapshot(vehicle=VehicleStatus(model=flown), wall_time_s=NOW))
    assert "PLAN 3fa2c1" in view.html and "REPLACED" not in view.html
    gone = replace(flown, state="replaced", replaced_by="rest:bob@127.0.0.1's plan 9d0e",
                   replaced_wall_s=NOW - 2.0)
    view = _strip(make_snapshot(vehicle=VehicleStatus(model=gone), wall_time_s=NOW))
    assert "PLAN 3fa2c1 REPLACED" in view.html and "rest:bob@127.0.0.1&#x27;s plan" in view.html


def test_a_tab_is_told_once_of_notices_for_its_operator():
    told: list = []
    tab = SimpleNamespace(who="dashboard:7", notify=lambda text, ok: told.append((text, ok)),
                          _told=None)
    before = Notice(NOW - 9, "push", "warn", "an old one, from before the tab connected",
                    to="dashboard:7")
    ClientView.tell(tab, (before,))
    mine = Notice(NOW, "push", "warn", "your push of plan a1 was replaced by ...",
                  to="dashboard:7", plan="a1")
    theirs = Notice(NOW, "push", "warn", "your push of plan b2 was replaced",
                    to="rest:bob@127.0.0.1", plan="b2")
    everyone = Notice(NOW, "link", "alarm", "link lost")  # for the strip, not a pop-up
    ClientView.tell(tab, (before, mine, theirs, everyone))
    ClientView.tell(tab, (before, mine, theirs, everyone))
    assert told == [(mine.text, False)]


def test_the_report_lists_the_reboots(tmp_path):
    folder = write_session_folder(tmp_path / "session")
    with (folder / "events.jsonl").open("a") as f:
        f.write(json.dumps({"wall_time_s": NOW, "reboot": {
            "number": 1, "evidence": REBOOT.evidence, "lost": list(REBOOT.lost),
            "interrupted": ["push by rest:alice@127.0.0.1 since 12:00:00"]}}) + "\n")
        f.write(json.dumps({"wall_time_s": NOW + 0.2, "reboot": {
            "number": 1, "reread": True, "reread_after_s": 0.2,
            "changed": {"NDI_BR": [-0.0867, -0.095]}}}) + "\n")
        f.write(json.dumps({"wall_time_s": NOW, "operator": {
            "wall_time_s": NOW, "who": "vehicle", "action": "reboot", "request": {},
            "ok": False, "message": "the vehicle rebooted at ...", "refusal": None}}) + "\n")
    record = report.read_session(folder)
    assert len(record.reboots) == 1 and record.reboots[0]["reread"]["reread_after_s"] == 0.2
    page = report.report_html(record, MODEL)
    assert "<h2>Vehicle reboots</h2>" in page and "812.4 s to 0.0 s" in page
    assert "NDI_BR -0.0867 → -0.095" in page and "0.2 s" in page and "motor 2" in page
    assert "<td>notice</td>" in page  # the reboot line is no refused request
    text = report.report_markdown(folder, MODEL, record=record)
    assert "## Vehicle reboots" in text and "vehicle reboots: 1" in text


class _Session:
    """What a card run reads of a session, with a reboot to come."""

    def __init__(self) -> None:
        self.snap = make_snapshot(vehicle=VehicleStatus(armed=True, excitation=False))
        self.model = MODEL
        self.recorder = None
        self.mirror = self  # the forecast's tracker listens to it too
        self.excitation = None  # (the mirror's: no excitation heard)

    def snapshot(self):
        return self.snap

    def subscribe(self, callback):
        return lambda: None


def test_a_reboot_ends_the_card_at_the_step_it_interrupts():
    session = _Session()
    run = CardRun(session, load_card(model_terms=tuple(MODEL.parameter_names)), "alice",
                  poll_s=0.01)
    run.start()
    time.sleep(0.2)  # the pre-flight step waits for its checks
    session.snap = replace(session.snap, vehicle=replace(session.snap.vehicle, boots=1,
                                                         reboot=REBOOT))
    assert run.wait(5.0)
    result = run.result()
    assert result["state"] == "failed"
    first = result["steps"][0]
    assert first["state"] == "failed" and "interrupted: the vehicle rebooted at" in \
        first["message"] and "the card stops here" in first["message"]
    assert all(s["state"] == "not run" for s in result["steps"][1:])
    run.close()
