"""The simulated vehicle and the station's MAVLink side, end to end over real UDP.

One flight: the vehicle (``gcs.sim.endpoint``, onboard FTR on, excitation on) flies
three times faster than the wall clock behind ``udpout:127.0.0.1:<port>``; the station
listens on ``udpin`` with the real ``Link``, turns telemetry into samples for its own
FTR, mirrors the onboard estimates, records a tlog, fetches and pushes parameters and
injects a motor fault. Everything on loopback, every wait bounded.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

import numpy as np
import pytest
from flying import FlyingVehicle, wait_for

from gcs.contract.commands import MavResult
from gcs.estimator.ftr import FourierRegression
from gcs.estimator.model import PAPER_TRUTH
from gcs.logs import read_tlog
from gcs.sim.vehicle import SimulatedVehicle
from gcs.telemetry.commands import CommandClient
from gcs.telemetry.link import Link, SampleFeed
from gcs.telemetry.mirror import OnboardMirror
from gcs.telemetry.params import ParamClient, push_values
from gcs.telemetry.tlog import TlogRecorder

SPEED = 3.0  # simulated seconds per wall second
MOTOR_TERMS = ("Br", "Cr", "Bp", "Cp")


@dataclass
class Session:
    vehicle: SimulatedVehicle
    link: Link
    feed: SampleFeed
    ftr: FourierRegression
    mirror: OnboardMirror
    recorder: TlogRecorder
    params: ParamClient
    commands: CommandClient
    samples: list = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def vehicle_t(self) -> float:
        return self.vehicle.t

    def station_estimates(self) -> dict[str, tuple[float, float]]:
        with self.lock:
            out = {}
            for est in self.ftr.estimates():
                if est.ok:
                    out.update({n: (v, s) for n, v, s in zip(
                        est.parameters, est.values, est.sigmas, strict=True)})
            return out


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    with FlyingVehicle(speed=SPEED) as flying:
        vehicle = flying.vehicle
        link = Link(flying.station_connection, heartbeat_timeout_s=2.0).start()
        feed = SampleFeed(link)
        ftr = FourierRegression(vehicle.firmware.model.select(("roll", "pitch")),
                                vehicle.firmware.estimator_config())
        mirror = OnboardMirror(vehicle.firmware.model, link)
        recorder = TlogRecorder(tmp_path_factory.mktemp("session") / "telemetry.tlog")
        recorder.attach(link)
        s = Session(vehicle, link, feed, ftr, mirror, recorder,
                    ParamClient(link, timeout_s=0.5), CommandClient(link, timeout_s=0.5))

        def on_sample(sample) -> None:
            with s.lock:
                s.samples.append(sample)
                s.ftr.update(sample.t_s, sample.signals)

        feed.subscribe(on_sample)
        try:
            yield s
        finally:
            feed.close()
            recorder.close()
            link.stop()


def test_link_comes_up_and_samples_arrive_in_order(session):
    wait_for(lambda: session.link.health().connected, 5.0, "the vehicle's heartbeat")
    assert session.link.vehicle == (1, 1)
    wait_for(lambda: len(session.samples) > 300, 10.0, "300 samples")
    with session.lock:
        t = np.array([x.t_s for x in session.samples])
    assert np.all(np.diff(t) > 0)
    np.testing.assert_allclose(np.median(np.diff(t)), 0.01, atol=1e-6)  # every tick
    health = session.link.health()
    assert health.bad_packets == 0 and health.loss_percent < 1.0, health.describe()


def test_parameters_are_fetched_whole(session):
    values = session.params.fetch_all()
    assert list(values) == session.vehicle.firmware.params.names()
    assert values["EXC_ENABLE"] == 1.0 and values["SYS_FAILURE_EN"] == 1.0


def test_station_ftr_and_onboard_mirror_both_find_the_truth(session):
    """After ~15 simulated seconds of excited hover both the station's FTR (on the
    decoded telemetry) and the vehicle's own (mirrored) are within 5 % of the truth,
    and within their 3-sigma bounds."""
    wait_for(lambda: session.vehicle_t() > 16.0, 30.0, "16 simulated seconds")
    station = session.station_estimates()
    onboard = {}
    for est in session.mirror.latest().values():
        if est.ok:
            onboard.update({n: (v, s) for n, v, s in zip(
                est.parameters, est.values, est.sigmas, strict=True)})
    model = session.vehicle.firmware.model
    for name in MOTOR_TERMS:
        truth = PAPER_TRUTH.value(model, name)
        for source, found in (("station", station), ("onboard", onboard)):
            assert name in found, (source, name, sorted(found))
            value, sigma = found[name]
            assert value == pytest.approx(truth, rel=0.05), (source, name, value, truth)
            assert abs(value - truth) < 3 * sigma + 1e-4, (source, name, value, sigma)


def test_a_pushed_model_lands_whole_and_reads_back(session):
    model = session.vehicle.firmware.model
    proposed = PAPER_TRUTH.scaled_effectiveness(0.95)
    result = session.params.push_model(push_values(model, proposed), model=model)
    assert result.commits_after == result.commits_before + 1
    ndi = session.vehicle.firmware.ndi

    def flown() -> bool:  # the NDI takes a commit on its next tick
        return all(ndi.params.value(model, name) == pytest.approx(
            proposed.value(model, name), rel=1e-6) for name in MOTOR_TERMS)

    wait_for(flown, 2.0, "the NDI to fly the pushed model")


def test_an_injected_fault_is_reported_back_with_its_motor(session):
    assert session.commands.inject_failure(2) == MavResult.ACCEPTED
    cut_t = session.vehicle_t()

    def settled() -> bool:
        # named first, then refined as the isolation gathers a second of evidence
        return any(e.axis == "roll" and e.motor == 2 and e.relative_change is not None
                   and -0.4 < e.relative_change < -0.2 for e in session.mirror.events)

    wait_for(settled, 10.0, "the roll change event: motor 2, about -30 %")
    assert [e.axis for e in session.mirror.events] == ["roll"], session.mirror.events
    event = session.mirror.events[0]
    assert event.motor == 2 and abs(event.onset_t - cut_t) < 0.5, event
    assert session.commands.clear_failure() == MavResult.ACCEPTED


def test_the_recorded_tlog_reads_back_as_the_samples_received(session):
    with session.lock:  # first: each sample's packets were recorded before it was made
        received = np.array([x.t_s for x in session.samples])
    session.recorder.flush()
    log = read_tlog(session.recorder.path)
    assert len(log) >= 0.99 * received.size
    # the same vehicle clock: every sample the station used is in the log
    assert np.isin(np.round(received, 6), np.round(log.t, 6)).mean() > 0.99
