"""PX4 ULog (``.ulg``) flight logs, read with pyulog (imported on first use).

Body rates from the first ``sensor_combined`` instance (``gyro_rad[0..2]``, rad/s), one
sample each; motor commands from the first ``actuator_outputs`` instance (``output[n]``,
the PWM the outputs drive, us), the channels that drive motors 1..4 by the log's
parameters (``PWM_MAIN_FUNCn`` with the rotor geometry or the airframe number:
``gcs.contract.autopilots.px4_frame``), else the first four; each rate sample paired
with the latest command at or before it (``gcs.logs.binary.zero_order_hold``). Times
from the messages' ``timestamp`` (us since boot). The frame from the same parameters,
else ``frame``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gcs.contract.autopilots import PX4
from gcs.logs.binary import finish, frame_from_params, frame_note, hold_notes, zero_order_hold
from gcs.logs.flightlog import FlightLog, LogFormatError, register_reader

RATE_TOPIC = "sensor_combined"
MOTOR_TOPIC = "actuator_outputs"


def read_ulog(path: str | Path, frame: str | None = None) -> FlightLog:
    """Read a PX4 ULog (module docstring). ``LogFormatError`` for a file pyulog cannot
    read, or one without gyro data or motor outputs."""
    path = Path(path)
    try:
        from pyulog import ULog
    except ImportError as exc:  # pragma: no cover - a dependency
        raise LogFormatError(f"{path}: reading a PX4 log needs pyulog ({exc})") from None
    try:
        ulog = ULog(str(path), [RATE_TOPIC, MOTOR_TOPIC])
    except Exception as exc:  # pyulog raises whatever it meets in a bad file
        raise LogFormatError(f"{path}: not a readable PX4 ULog ({exc})") from None
    topics = {(d.name, d.multi_id): d.data for d in ulog.data_list}
    sensors, outputs = topics.get((RATE_TOPIC, 0)), topics.get((MOTOR_TOPIC, 0))
    if sensors is None or not sensors["timestamp"].size:
        raise LogFormatError(f"{path}: no {RATE_TOPIC} messages: a PX4 log without gyro data")
    if outputs is None or not outputs["timestamp"].size:
        raise LogFormatError(f"{path}: no {MOTOR_TOPIC} messages (motor outputs) in the log")
    notes = []
    found = frame_from_params(dict(ulog.initial_parameters), "the log's parameter", PX4)
    note = frame_note(found)
    if note:
        notes.append(note)
    channels = (1, 2, 3, 4) if found is None or found.frame is None else found.channels
    missing = [c for c in channels if f"output[{c - 1}]" not in outputs]
    if missing:
        raise LogFormatError(f"{path}: {MOTOR_TOPIC} has no output[{missing[0] - 1}], where "
                             "a motor is")
    rate_t = sensors["timestamp"].astype(np.float64) * 1e-6
    gyro = np.column_stack([sensors[f"gyro_rad[{i}]"] for i in range(3)]).astype(np.float64)
    motor_t = outputs["timestamp"].astype(np.float64) * 1e-6
    motors = np.column_stack([outputs[f"output[{c - 1}]"] for c in channels]).astype(np.float64)
    held, values, age = zero_order_hold(rate_t, motor_t, motors)
    notes += hold_notes(held, age, motor_t, RATE_TOPIC, MOTOR_TOPIC)
    file_frame = found.frame if found is not None else None
    return finish(path, rate_t[held], np.column_stack([gyro[held], values]),
                  file_frame=file_frame, frame=frame, rejected_rows=int((~held).sum()),
                  notes=notes)


register_reader((".ulg",), read_ulog)
