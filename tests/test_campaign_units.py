"""The campaign's parts on their own, without a cluster or a browser: the type of an
upload told from its content, the names an upload may come with, the cache key, the
digests' record, the pictures, the listing's words, the linear flights' truth, and the
index leaving alone a log being written."""

from __future__ import annotations

import os
import re
import struct
import time

import pytest

from gcs.campaign import folder as campaign_folder
from gcs.campaign import svg
from gcs.campaign.engine import Campaign
from gcs.campaign.folder import CampaignFolder, flight_key
from gcs.campaign.listing import listing_row
from gcs.campaign.upload import UploadError, check_names, sniff, stored_name
from gcs.estimate import EstimateOptions, estimate_file
from gcs.sim.logbook import fly_linear_csv


def test_an_uploads_type_is_told_from_its_content_not_its_name():
    stamp = struct.pack(">Q", 1_780_000_000 * 10**6)
    assert sniff(stamp + b"\xfd\x1c\x00\x00" + bytes(40))[0] == ".tlog"
    assert sniff(stamp + b"\xfe\x09" + bytes(20))[0] == ".tlog"
    assert sniff(b"\xa3\x95\x80\x80" + bytes(80))[0] == ".bin"
    assert sniff(b"ULog\x01\x12\x35\x01" + bytes(20))[0] == ".ulg"
    assert sniff(b"t,p,q,r,u1,u2,u3,u4\n0.01,0,0,0,1500,1500,1500,1500\n")[0] == ".csv"
    assert sniff("\ufefft, p, q, r, u1, u2, u3, u4\r\n".encode())[0] == ".csv"
    for head, said in ((b"", "empty"), (b"%PDF-1.7\n\xe2\xe3\xcf\xd3" + bytes(100), "binary"),
                       (b"\x7fELF\x02\x01\x01" + bytes(100), "binary"),
                       (b"#!/bin/sh\nrm -rf /\n", "not a CSV log"),
                       (bytes(8) + b"\xfd" + bytes(30), "binary"),  # no plausible stamp
                       (b"t,p,q,r\n1,2,3,4\n", "not a CSV log")):
        suffix, what = sniff(head)
        assert suffix is None and said in what, (head[:10], what)


@pytest.mark.parametrize("vehicle, name", [
    ("v03", "../flight.tlog"), ("v03", "a/b.tlog"), ("v03", "a\\b.tlog"), ("v03", ".."),
    ("v03", "x\x00.tlog"), ("v03", "bad\nname.csv"), ("../v03", "f.tlog"), (".hidden", "f.tlog"),
    ("v/03", "f.tlog"), ("", "f.tlog"), (None, "f.tlog"), ("x" * 41, "f.tlog"),
    (".campaign", "f.tlog"), ("v03", "a..b/../c.csv"),
])
def test_names_that_are_paths_are_refused_not_cleaned(vehicle, name):
    with pytest.raises(UploadError) as refused:
        check_names(vehicle, name)
    assert refused.value.status == 400


def test_a_stored_name_keeps_a_date_and_loses_everything_else():
    assert check_names("v-03.b", "2026-05-28 flight #2.TLOG") == ("v-03.b",
                                                                   "2026-05-28 flight #2.TLOG")
    name = stored_name("2026-05-28 flight #2.TLOG", "0123456789abcdef", ".tlog")
    assert name == "2026-05-28-flight-2-0123456789.tlog"
    assert stored_name("???.csv", "ffffffffffffffff", ".csv") == "upload-ffffffffff.csv"


def test_the_cache_key_follows_content_and_the_numbers_options_only():
    base = flight_key([("f.csv", "d1")], {"threads": 1}, 1)
    assert flight_key([("f.csv", "d1")], {"threads": 4, "estimator": "ftr", "excited": False},
                      1) == base  # the same estimate asked for in other words
    assert flight_key([("g.csv", "d1")], {}, 1) != base  # names are part of a session's key
    assert flight_key([("f.csv", "d2")], {}, 1) != base
    assert flight_key([("f.csv", "d1")], {"frame": "x"}, 1) != base
    assert flight_key([("f.csv", "d1")], {}, 2) != base


def test_a_file_unchanged_in_size_and_time_is_not_read_again(tmp_path, monkeypatch):
    log = tmp_path / "a.csv"
    log.write_bytes(b"t,p,q,r,u1,u2,u3,u4\n")
    reads = []
    real = campaign_folder.file_digest
    monkeypatch.setattr(campaign_folder, "file_digest", lambda p: reads.append(p) or real(p))
    cache = CampaignFolder(tmp_path).create()
    first = cache.digest(log)
    assert cache.digest(log) == first and len(reads) == 1
    cache.save_digests()
    again = CampaignFolder(tmp_path).create()  # a re-visit: the record on disk
    assert again.digest(log) == first and len(reads) == 1
    log.write_bytes(b"t,p,q,r,u1,u2,u3,u5\n")  # the same size, another content and time
    os.utime(log, ns=(log.stat().st_atime_ns, log.stat().st_mtime_ns + 10**9))
    assert again.digest(log) != first and len(reads) == 2


def _point(vehicle, day, value, usable=True, **extra):
    return {"id": f"{vehicle}-{day}", "vehicle": vehicle, "x": 1.78e9 + day * 86400.0,
            "label": f"{vehicle} {day}", "value": value, "two_sigma": 0.002,
            "usable": usable, "flown": (-0.095, -0.095), **extra}


def test_the_trend_rings_the_flagged_flight_and_greys_what_is_not_usable():
    points = [_point("a", d, -0.095 + 0.001 * d) for d in range(4)]
    points += [_point("b", d, -0.094) for d in range(3)] + [_point("b", 3, -0.066, push=True)]
    points.append(_point("b", 4, -0.08, usable=False, verdict="not excited"))
    drawn = svg.trend_svg("Br", points, {"b": {"id": "b-3", "reason": "b: motor 2 dropped"}})
    assert re.findall(r"class='flag' data-vehicle='(\w)' data-id='([\w-]+)'", drawn) == [
        ("b", "b-3")]
    assert drawn.count("class='band'") == 2 and drawn.count("class='flown'") == 2
    assert drawn.count("class='push'") == 1 and "b: motor 2 dropped" in drawn
    hollow = re.findall(r"data-id='b-4'[^>]*fill='white'", drawn)
    assert hollow and "not usable: not excited" in drawn
    # the band holds the usable points only: b's last (unusable) point is not in it
    band = re.findall(r"<g class='series' data-vehicle='b'><polygon class='band' "
                      r"points='([^']+)'", drawn)[0]
    assert len(band.split()) == 2 * 4


def test_compare_marks_the_model_flown_and_an_off_scale_value():
    items = [_point("a", 0, -0.095, flown=(-0.095, -0.09)),
             _point("b", 1, -30.0, usable=False, verdict="not excited"),
             _point("c", 2, -0.066, fault=True)]
    drawn = svg.compare_svg("Br", items)
    assert drawn.count("class='flown'") == 2 + 1 + 1  # a's before and after; b's, c's before
    assert "flown after (changed in flight)" in drawn
    assert "class='point offscale'" in drawn and "off the scale" in drawn
    assert drawn.count("class='fault'") == 1


def test_ticks_are_round_numbers_covering_the_range():
    assert svg.nice_ticks(-0.0962, -0.0641) == pytest.approx([-0.09, -0.08, -0.07])
    assert svg.nice_ticks(-0.0962, -0.0641, 8) == pytest.approx(
        [-0.095, -0.09, -0.085, -0.08, -0.075, -0.07, -0.065])
    assert svg.nice_ticks(0.0, 1.0, 4) == pytest.approx([0.0, 0.25, 0.5, 0.75, 1.0])


def test_what_a_log_does_not_record_is_said_so_not_none():
    rows = [{"axis": "roll", "verdict": "ok", "trusted": True, "poorly_determined": "Ar",
             "excitation": "identified", "band_hz": "0.1-3", "Br": -0.09,
             "Br_2sigma": 0.002, "explained_held_out": 0.99, "actuator_lag_ms": 0.0,
             "actuator_delay_ms": 0.0, "actuator_from": "default", "error": None}]
    plain = listing_row({"id": "x", "kind": "csv"}, {"rows": rows, "flown": {}})
    assert (plain["card"], plain["faults"], plain["pushes"]) == ("not recorded",) * 3
    assert plain["axes"]["roll"]["verdict"] == "poorly determined"  # usable, Ar wide
    assert plain["terms"]["Br"] == [-0.09, 0.002, True]
    session = listing_row({"id": "y", "kind": "session"},
                          {"rows": rows, "flown": {"recorded": True}})
    assert (session["card"], session["faults"], session["pushes"]) == ("none run", "none",
                                                                      "none")
    assert plain["fit"] == "99 % held out" and plain["excitation"] == "identified: roll"


def test_a_linear_flight_is_the_model_it_says(tmp_path):
    """``fly_linear_csv``'s truth is what ``gcs estimate`` finds in it: a healthy flight's
    motor terms near the paper's, a motor cut 30 % seen as 30 % less."""

    def br(path) -> float:
        result = estimate_file(EstimateOptions(log_path=str(path)))
        roll = next(e for e in result.final if e.axis == "roll")
        return float(roll.values[roll.parameters.index("Br")])

    healthy = fly_linear_csv(tmp_path / "a.csv", seed=1, duration_s=30.0)
    cut = fly_linear_csv(tmp_path / "b.csv", seed=1, duration_s=30.0, degraded_motor=2)
    assert healthy.effectiveness[0][1] == pytest.approx(-0.095)
    assert cut.effectiveness[0][1] == pytest.approx(-0.095 * 0.7)
    a, b = br(tmp_path / "a.csv"), br(tmp_path / "b.csv")
    assert a == pytest.approx(-0.095, rel=0.08)
    assert b / a == pytest.approx(0.7, abs=0.04)


def test_a_log_being_written_waits_and_needs_no_cluster(tmp_path):
    """A file written within the last ``settle_s`` (or the station's live session) is
    left until it is quiet: nothing is sent to a cluster for it."""
    (tmp_path / "v1").mkdir()
    fly_linear_csv(tmp_path / "v1" / "now.csv", duration_s=2.0)
    live = tmp_path / "20261224-101500"
    live.mkdir()
    (live / "telemetry.tlog").write_bytes(b"")
    os.utime(live / "telemetry.tlog", (time.time() - 3600, time.time() - 3600))
    with Campaign(tmp_path, settle_s=600.0, busy=lambda: (live,)) as campaign:
        deadline = time.monotonic() + 20
        while campaign.progress()["scanned_wall_s"] is None and time.monotonic() < deadline:
            time.sleep(0.05)
        progress = campaign.progress()
        rows = {r["path"]: r for r in campaign.snapshot()["flights"]}
    assert progress["by_state"]["being written"] == 2 and progress["cluster"] == "not started"
    assert rows["v1/now.csv"]["state"] == rows["20261224-101500"]["state"] == "being written"
