"""PX4 ULogs through ``gcs estimate``'s reader (``gcs.logs.ulog``): the SITL flight of
``tests/data`` read by pyulog's topics, paired and framed as the other binary readers
do, and a file that is not a ULog refused in words; ``gcs fleet`` and the campaign then
find .ulg logs too."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from pyulog import ULog

from gcs.fleet import find_logs
from gcs.logs import LogFormatError, read_log, supported_suffixes

ULG = Path(__file__).parent / "data" / "px4_sitl_flight.ulg"


def test_a_px4_flight_is_read_as_its_topics_say():
    log = read_log(ULG)
    ulog = ULog(str(ULG), ["sensor_combined", "actuator_outputs"])
    sensors = next(d.data for d in ulog.data_list if d.name == "sensor_combined")
    outputs = next(d.data for d in ulog.data_list if d.name == "actuator_outputs")
    assert log.frame == "x" and any("CA_ROTOR0..3 geometry" in n for n in log.notes)
    assert len(log) == sensors["timestamp"].size  # every gyro sample after the first output
    assert np.allclose(log.t, sensors["timestamp"][-len(log):] * 1e-6)
    assert np.allclose(log.signals[:, 0], sensors["gyro_rad[0]"][-len(log):])
    # the last sample holds the last output at or before it, motor by motor
    last = np.searchsorted(outputs["timestamp"], sensors["timestamp"][-1], side="right") - 1
    assert list(log.signals[-1, 3:]) == [float(outputs[f"output[{i}]"][last]) for i in range(4)]
    assert 900.0 <= log.signals[:, 3:].min() and log.signals[:, 3:].max() <= 2000.0


def test_a_file_that_is_not_a_ulog_is_refused_in_words(tmp_path):
    bad = tmp_path / "notes.ulg"
    bad.write_bytes(b"not a ulog at all\n" * 20)
    with pytest.raises(LogFormatError, match="not a readable PX4 ULog"):
        read_log(bad)
    cut = tmp_path / "cut.ulg"
    cut.write_bytes(ULG.read_bytes()[:4000])  # the header and parameters, no data
    with pytest.raises(LogFormatError, match="no sensor_combined messages"):
        read_log(cut)


def test_the_fleets_finder_finds_ulogs(tmp_path):
    assert ".ulg" in supported_suffixes()
    (tmp_path / "px4-a").mkdir()
    (tmp_path / "px4-a" / "flight.ulg").write_bytes(ULG.read_bytes())
    assert [(Path(f.path).name, f.vehicle) for f in find_logs([tmp_path])] == [
        ("flight.ulg", "px4-a")]
