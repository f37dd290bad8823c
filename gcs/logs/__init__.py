"""Flight-log readers, one module per format, behind one interface: a file in, a
cleaned ``FlightLog`` out (``read_log`` picks the reader by the file's suffix).

- ``flightlog``:  ``FlightLog``, the cleaning every reader ends in, the registry;
- ``csvlog``:     CSV ``t,p,q,r,u1,u2,u3,u4`` (``.csv``);
- ``tlog``:       MAVLink telemetry logs (``.tlog``), file format in ``tlogformat``;
- ``dataflash``:  ArduPilot DataFlash logs (``.bin``);
- ``ulog``:       PX4 ULogs (``.ulg``, pyulog);
- ``binary``:     what the binary readers share (pairing rates with motor commands,
  the autopilots' frame parameters).

A reader's ``frame`` argument applies only when the file does not say its frame.
"""

from gcs.logs.csvlog import CSV_COLUMNS as CSV_COLUMNS
from gcs.logs.csvlog import read_csv_log as read_csv_log
from gcs.logs.csvlog import write_csv_log as write_csv_log
from gcs.logs.dataflash import read_dataflash_log as read_dataflash_log
from gcs.logs.flightlog import FlightLog as FlightLog
from gcs.logs.flightlog import LogFormatError as LogFormatError
from gcs.logs.flightlog import build_log as build_log
from gcs.logs.flightlog import read_log as read_log
from gcs.logs.flightlog import register_reader as register_reader
from gcs.logs.flightlog import supported_suffixes as supported_suffixes
from gcs.logs.tlog import TLOG_RATE_MESSAGES as TLOG_RATE_MESSAGES
from gcs.logs.tlog import TlogParameter as TlogParameter
from gcs.logs.tlog import read_tlog as read_tlog
from gcs.logs.tlog import tlog_packets as tlog_packets
from gcs.logs.tlog import tlog_parameters as tlog_parameters
from gcs.logs.ulog import read_ulog as read_ulog
