"""The station's worker process (gcs.server.worker): a session's archive made there is
the one made in the station's process, a disk's refusal comes back as the OSError it
was, a refused job as a ValueError, and a worker that died is replaced by the next
call."""

from __future__ import annotations

import errno
import os
import re
import zipfile

import pytest
from dashboard_fakes import MODEL
from test_report import _session

from gcs.server import report
from gcs.server.worker import Worker


@pytest.fixture
def worker():
    made = Worker("gcs-test-worker")
    yield made
    made.close()
    assert not made.alive


MADE_AT = re.compile(rb"made \d{4}-\d\d-\d\d \d\d:\d\d:\d\d")


def _members(path) -> dict[str, bytes]:
    """The archive's files, the report's time of making left out."""
    with zipfile.ZipFile(path) as archive:
        return {name: MADE_AT.sub(b"made", archive.read(name))
                for name in archive.namelist()}


def test_an_archive_made_by_the_worker_is_the_one_made_here(worker, tmp_path):
    folder = _session(tmp_path)
    live = {"link": "link up, 100 Hz IMU"}
    here = report.write_archive(folder, tmp_path / "here.zip", MODEL, live)
    there = worker.call("archive", {"folder": str(folder), "path": str(tmp_path / "there.zip"),
                                    "model": MODEL, "live": live})
    assert there == str(tmp_path / "there.zip") and worker.alive
    assert worker._process.pid != os.getpid()
    ours, theirs = _members(here), _members(there)
    assert set(ours) >= {"report.html", "report.md", "estimates.png", "roll.png",
                         "telemetry.tlog", "events.jsonl"}
    assert ours == theirs  # the same files, the same report, the same figures' bytes


def test_the_disk_refusing_the_archive_comes_back_as_an_oserror(worker, tmp_path):
    folder = _session(tmp_path)
    with pytest.raises(OSError) as raised:
        worker.call("archive", {"folder": str(folder), "model": MODEL,
                                "path": str(tmp_path / "no such folder" / "s.zip")})
    assert raised.value.errno == errno.ENOENT
    assert "cannot write the archive" in str(raised.value) and "free" in str(raised.value)
    assert worker.alive  # the job failed, not the worker


def test_a_refused_job_is_a_valueerror_and_a_dead_worker_is_replaced(worker, tmp_path):
    with pytest.raises(ValueError, match="TypeError"):  # a job's own bug, told
        worker.call("archive", {"folder": str(tmp_path), "model": MODEL, "figures": 3})
    assert worker.alive
    first = worker._process.pid
    worker._process.kill()
    worker._process.join(5.0)
    folder = _session(tmp_path)
    written = worker.call("archive", {"folder": str(folder), "model": MODEL,
                                      "path": str(tmp_path / "s.zip")})
    assert written == str(tmp_path / "s.zip") and worker._process.pid != first
    with pytest.raises(KeyError):
        worker.call("no such job", None)
