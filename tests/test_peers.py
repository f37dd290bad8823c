"""Standard ground stations against the simulated vehicle, on loopback UDP: MAVSDK
(PyPI ``mavsdk``: its C++ core is bundled in the wheel) and MAVProxy (PyPI
``mavproxy``, run as a subprocess), each on a vehicle of its own that listens
(``udpin``) and flies faster than the wall clock.

What they must find: parameters with their types (MAVSDK reads an integer parameter
with ``get_param_int``), sets that verify, failure injection refused then accepted,
SYS_STATUS, empty mission, fence and rally lists, arm, a disarm refused in the air,
a landing that disarms, and a long STATUSTEXT read whole; MAVProxy's parameter
download falls back from FTP at once. A peer that is not installed is skipped. Every
wait is bounded; the whole file takes about 15 s.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from flying import ServedVehicle, wait_for

from gcs.contract import parameters as P

SPEED = 2.0  # simulated seconds per wall second


# -- MAVSDK ---------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def mavsdk_vehicle():
    mavsdk = pytest.importorskip("mavsdk")
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.failure import Failure
    from mavsdk.plugins.mission_raw import MissionRaw
    from mavsdk.plugins.param import Param
    from mavsdk.plugins.telemetry import Telemetry

    with ServedVehicle(speed=SPEED, armed=False, max_wall_s=60.0) as served:
        sdk = mavsdk.Mavsdk(mavsdk.Configuration.create_with_component_type(
            mavsdk.ComponentType.GROUND_STATION))
        try:
            url = served.client_connection.replace("udpout:", "udpout://")
            assert sdk.add_any_connection(url) == mavsdk.ConnectionResult.SUCCESS
            system = sdk.first_autopilot(10.0)
            assert system is not None, "MAVSDK found no autopilot"
            plugins = {"param": Param(system), "failure": Failure(system),
                       "telemetry": Telemetry(system), "action": Action(system),
                       "mission": MissionRaw(system)}
            yield served, plugins
        finally:
            sdk.destroy()


def test_mavsdk_reads_every_parameter_with_its_type(mavsdk_vehicle):
    served, sdk = mavsdk_vehicle
    store = served.vehicle.firmware.params
    assert sdk["param"].get_param_int(P.SYS_FAILURE_EN) == 0  # an int, not WRONG_TYPE
    assert sdk["param"].get_param_float(P.FTR_LAMBDA) == pytest.approx(0.999)
    every = sdk["param"].get_all_params()
    ints = {p.name: p.value for p in every.int_params}
    floats = {p.name: p.value for p in every.float_params}
    integer = {n for n, s in store.specs.items() if s.integer}
    assert set(ints) == integer and set(floats) == set(store.names()) - integer
    assert ints == {n: int(store.get(n)) for n in integer}
    assert all(floats[n] == pytest.approx(store.get(n), rel=1e-6) for n in floats)


def test_mavsdk_sets_parameters_and_injects_a_failure_once_allowed(mavsdk_vehicle):
    from mavsdk.plugins.failure import FailureError, FailureResult, FailureType, FailureUnit

    served, sdk = mavsdk_vehicle
    fw = served.vehicle.firmware
    with pytest.raises(FailureError) as refused:
        sdk["failure"].inject(FailureUnit.SYSTEM_MOTOR, FailureType.WRONG, 2)
    assert refused.value.result == FailureResult.DENIED
    sdk["param"].set_param_int(P.SYS_FAILURE_EN, 1)
    sdk["param"].set_param_float(P.EXC_AMP_RP, 45.0)
    assert (fw.params.get(P.SYS_FAILURE_EN), fw.params.get(P.EXC_AMP_RP)) == (1.0, 45.0)
    sdk["failure"].inject(FailureUnit.SYSTEM_MOTOR, FailureType.WRONG, 2)
    assert fw.output_scale.tolist() == [1.0, 0.7, 1.0, 1.0]
    sdk["failure"].inject(FailureUnit.SYSTEM_MOTOR, FailureType.OK, 0)
    assert fw.output_scale.tolist() == [1.0] * 4


def test_mavsdk_sees_sys_status_and_empty_mission_fence_and_rally(mavsdk_vehicle):
    served, sdk = mavsdk_vehicle
    wait_for(lambda: sdk["telemetry"].health().is_gyrometer_calibration_ok, 5.0,
             "SYS_STATUS (gyro healthy)")
    health = sdk["telemetry"].health()
    assert health.is_accelerometer_calibration_ok and health.is_armable
    assert sdk["mission"].download_mission() == []
    assert sdk["mission"].download_geofence() == []
    assert sdk["mission"].download_rallypoints() == []


def test_mavsdk_commits_once_and_reads_a_refused_commits_long_statustext(mavsdk_vehicle):
    from mavsdk.plugins.param import ParamError

    served, sdk = mavsdk_vehicle
    texts: list[str] = []
    sdk["telemetry"].subscribe_status_text(lambda status, *_: texts.append(status.text))
    sdk["param"].set_param_float("NDI_BR", 0.095)  # the wrong sign: the commit is refused
    with pytest.raises(ParamError):  # it reads 0, not the 1 written: MAVSDK gives up
        sdk["param"].set_param_int(P.COMMIT, 1)
    wait_for(lambda: texts, 3.0, "the refusal's STATUSTEXT")
    assert texts[0] == ("PARAM NDI_COMMIT=1 model refused: roll: motor 2 effectiveness "
                        "+0.095 has the wrong sign for a plus frame (geometry says negative)")
    sdk["param"].set_param_float("NDI_BR", -0.095)  # staged back: nothing left to commit
    sdk["param"].set_param_int(P.COMMIT, 1)
    assert served.vehicle.firmware.params.commits == 0
    sdk["param"].set_param_float("NDI_CR", 0.08)  # a change to commit: once, echoed 1
    sdk["param"].set_param_int(P.COMMIT, 1)
    assert served.vehicle.firmware.params.commits == 1
    assert sdk["param"].get_param_int(P.COMMITS) == 1


def test_mavsdk_arms_is_refused_a_disarm_in_the_air_and_lands(mavsdk_vehicle):
    from mavsdk.plugins.action import ActionError, ActionResult

    served, sdk = mavsdk_vehicle
    fw = served.vehicle.firmware
    assert not sdk["telemetry"].armed()
    sdk["action"].arm()
    wait_for(sdk["telemetry"].armed, 3.0, "MAVSDK to see the vehicle armed")
    wait_for(lambda: not fw.landed, 3.0, "the take-off")
    with pytest.raises(ActionError) as refused:
        sdk["action"].disarm()
    assert refused.value.result == ActionResult.COMMAND_DENIED and fw.armed
    sdk["action"].land()
    wait_for(lambda: not sdk["telemetry"].armed(), 10.0, "the landing and its disarm")
    assert fw.landed and not fw.armed


# -- MAVProxy -------------------------------------------------------------------------------
MAVPROXY = Path(sys.executable).with_name("mavproxy.py")


class MavProxy:
    """MAVProxy as a subprocess on stdin/stdout, its output collected with times."""

    def __init__(self, connection: str, workdir: Path) -> None:
        self.started = time.monotonic()
        self.lines: list[tuple[float, str]] = []
        self._lock = threading.Lock()
        self.proc = subprocess.Popen(
            [str(MAVPROXY), f"--master={connection}", "--no-state", "--source-system=250",
             "--default-modules=link,param,ftp,wp,fence,rally,cmdlong"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True, cwd=workdir, bufsize=1, env={**os.environ, "MAVLINK20": "1"})
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            with self._lock:
                self.lines.append((time.monotonic() - self.started, line.rstrip()))

    def send(self, command: str) -> None:
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def wait_line(self, pattern: str, timeout_s: float) -> tuple[float, re.Match]:
        """(time since start, match) of the first output line matching ``pattern``."""
        regex = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                for t, line in self.lines:
                    if (found := regex.search(line)) is not None:
                        return t, found
            time.sleep(0.05)
        with self._lock:
            said = "\n".join(line for _, line in self.lines[-20:])
        raise AssertionError(f"MAVProxy never printed {pattern!r}; it said:\n{said}")

    def close(self) -> None:
        self.proc.kill()
        self.proc.wait(timeout=5.0)


@pytest.fixture(scope="module")
def mavproxy(tmp_path_factory):
    if not MAVPROXY.exists():
        pytest.skip("MAVProxy is not installed (pip install mavproxy)")
    with ServedVehicle(speed=SPEED, max_wall_s=60.0) as served:
        proxy = MavProxy(served.client_connection, tmp_path_factory.mktemp("mavproxy"))
        try:
            yield served, proxy
        finally:
            proxy.close()


def test_mavproxy_downloads_every_parameter_without_waiting_for_ftp(mavproxy):
    served, proxy = mavproxy
    seen, _ = proxy.wait_line(r"Detected vehicle 1:1", 10.0)
    done, found = proxy.wait_line(r"Received (\d+) parameters", 10.0)
    assert int(found.group(1)) == len(served.vehicle.firmware.params.names())
    # FTP is tried first; it is refused at once, so the list follows within a second or
    # two (MAVProxy checks once a second), not after its 8 s FTP timeout
    assert done - seen < 3.0, f"{done - seen:.1f} s from the heartbeat to the parameters"


def test_mavproxy_sets_parameters_and_commits_once(mavproxy):
    served, proxy = mavproxy
    store = served.vehicle.firmware.params
    proxy.wait_line(r"Received \d+ parameters", 10.0)
    proxy.send("param set EXC_AMP_Y 65")
    proxy.send("param set NDI_CR 0.08")
    wait_for(lambda: store.get("EXC_AMP_Y") == 65.0 and store.get("NDI_CR") == pytest.approx(
        0.08), 5.0, "MAVProxy's sets")
    # MAVProxy sends REAL32 1.0 (it casts for any autopilot but PX4) and retries until
    # the echo reads as it expects: the trigger commits once however often it comes
    proxy.send("param set NDI_COMMIT 1")
    wait_for(lambda: store.commits == 1, 5.0, "the commit")
    time.sleep(2.5)  # MAVProxy's retries, a second apart
    assert store.commits == 1 and store.get(P.COMMIT) == 1.0


def test_mavproxy_finds_empty_lists_and_reads_a_long_statustext(mavproxy):
    served, proxy = mavproxy
    proxy.wait_line(r"Received \d+ parameters", 10.0)
    for command, what in (("wp list", "waypoints"), ("fence list", "fence items"),
                          ("rally list", "rally items")):
        proxy.send(command)
        proxy.wait_line(rf"Requesting 0 {what}", 5.0)
    proxy.send("param set NDI_BY1 0.0014")  # the wrong sign for motor 1
    proxy.send("param set NDI_COMMIT 1")
    _, found = proxy.wait_line(r"PARAM NDI_COMMIT=1 model refused: (.*)$", 5.0)
    assert found.group(1).startswith("yaw: ") and found.group(1).endswith(")")
    assert len(found.group(0)) > 50  # whole: MAVProxy joined the chunks
