"""The onboard software (gcs.sim.firmware): fault injection, excitation, parameters
into the NDI, the one-tick pipeline, the serial link, the gyro filter and the
FTR_ADAPT gate.

Most tests drive ``Firmware.tick`` with hand-made IMU readings (no plant), so every
number is known; the adaptation test flies the simulated vehicle, whose truth is
``PAPER_TRUTH``.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from gcs.contract.commands import (
    FAILURE_TYPE_OFF,
    FAILURE_TYPE_OK,
    FAILURE_TYPE_WRONG,
    FAILURE_UNIT_SYSTEM_MOTOR,
    MavResult,
)
from gcs.controller.ndi import NdiGains
from gcs.estimator.model import PAPER_TRUTH, AxisEstimate, plus_model
from gcs.sim.firmware import (
    Firmware,
    FirmwareConfig,
    LowPass2,
    SerialLink,
    SerialLinkConfig,
)
from gcs.sim.plant import ImuReading
from gcs.sim.vehicle import SimulatedVehicle

MODEL = plus_model()
DT = 0.01
U0 = 1000.0  # zero-thrust command (MotorLimits.min_us)


def imu(t: float, roll: float = 0.0, pitch: float = 0.0, p: float = 0.0,
        q: float = 0.0) -> ImuReading:
    """A reading at 1 m (the altitude setpoint), level unless told."""
    return ImuReading(t, np.array([p, q, 0.0]), roll, pitch, 0.0, 1.0, 0.0)


def firmware(**params: float) -> Firmware:
    return Firmware(initial_model=PAPER_TRUTH, param_overrides=params or None)


def wobble(k: int) -> ImuReading:
    """A reading whose attitude and rates change every tick, so every tick's NDI
    command differs from the last (the pipeline test needs that)."""
    t = k * DT
    return imu(t, roll=0.05 * np.sin(3.0 * t), pitch=0.04 * np.cos(2.0 * t),
               p=0.3 * np.cos(3.0 * t), q=-0.2 * np.sin(2.0 * t))


# -- fault injection (MAV_CMD_INJECT_FAILURE) --------------------------------------


def test_inject_failure_denied_until_enabled():
    """SYS_FAILURE_EN = 0 (default): DENIED (2) and nothing is scaled."""
    fw = firmware()
    assert fw.params.get("SYS_FAILURE_EN") == 0.0
    assert fw.inject_failure(FAILURE_UNIT_SYSTEM_MOTOR, FAILURE_TYPE_WRONG, 2) == MavResult.DENIED
    assert MavResult.DENIED == 2
    np.testing.assert_array_equal(fw.output_scale, np.ones(4))


def test_inject_failure_other_unit_unsupported():
    """Another failure unit (e.g. 0, gyro) is UNSUPPORTED (3), enabled or not."""
    fw = firmware()
    assert fw.inject_failure(0, FAILURE_TYPE_WRONG, 2) == MavResult.UNSUPPORTED == 3
    fw.params.set("SYS_FAILURE_EN", 1)
    assert fw.inject_failure(0, FAILURE_TYPE_WRONG, 2) == MavResult.UNSUPPORTED
    assert fw.inject_failure(FAILURE_UNIT_SYSTEM_MOTOR, 99, 2) == MavResult.UNSUPPORTED
    assert fw.inject_failure(FAILURE_UNIT_SYSTEM_MOTOR, FAILURE_TYPE_WRONG, 5) == MavResult.FAILED
    np.testing.assert_array_equal(fw.output_scale, np.ones(4))


def test_cut_scales_the_applied_output_not_the_reported_command():
    """After enabling: ACCEPTED (0); motor 2's applied output is 1000 + 0.7 (u - 1000)
    while telemetry (motor_us) keeps the nominal command; other motors untouched."""
    fw = firmware(SYS_FAILURE_EN=1)
    for k in range(5):
        fw.tick(wobble(k))
    assert fw.inject_failure(FAILURE_UNIT_SYSTEM_MOTOR, FAILURE_TYPE_WRONG, 2) == MavResult.ACCEPTED
    np.testing.assert_array_equal(fw.output_scale, [1.0, 0.7, 1.0, 1.0])
    for k in range(5, 25):
        out = fw.tick(wobble(k))
        assert out.motor_us[1] > 1100.0  # a hover command, so the cut is visible
        assert out.applied_us[1] == pytest.approx(U0 + 0.7 * (out.motor_us[1] - U0), abs=1e-9)
        np.testing.assert_array_equal(out.applied_us[[0, 2, 3]], out.motor_us[[0, 2, 3]])
        np.testing.assert_array_equal(out.output_scale, [1.0, 0.7, 1.0, 1.0])


def test_cut_scale_follows_fail_mot_scale():
    """FAIL_MOT_SCALE sets the cut (0.5 here); FAILURE_TYPE_OFF is scale 0."""
    fw = firmware(SYS_FAILURE_EN=1, FAIL_MOT_SCALE=0.5)
    fw.inject_failure(FAILURE_UNIT_SYSTEM_MOTOR, FAILURE_TYPE_WRONG, 3)
    out = fw.tick(imu(0.0))
    assert out.applied_us[2] == pytest.approx(U0 + 0.5 * (out.motor_us[2] - U0))
    fw.inject_failure(FAILURE_UNIT_SYSTEM_MOTOR, FAILURE_TYPE_OFF, 3)
    assert fw.tick(imu(DT)).applied_us[2] == pytest.approx(U0)


def test_failure_ok_clears_and_motor_zero_means_all():
    """FAILURE_TYPE_OK clears; motor 0 addresses all four motors."""
    fw = firmware(SYS_FAILURE_EN=1)
    fw.inject_failure(FAILURE_UNIT_SYSTEM_MOTOR, FAILURE_TYPE_WRONG, 0)
    np.testing.assert_array_equal(fw.output_scale, np.full(4, 0.7))
    out = fw.tick(imu(0.0))
    np.testing.assert_allclose(out.applied_us, U0 + 0.7 * (out.motor_us - U0))
    assert fw.inject_failure(FAILURE_UNIT_SYSTEM_MOTOR, FAILURE_TYPE_OK, 4) == MavResult.ACCEPTED
    np.testing.assert_array_equal(fw.output_scale, [0.7, 0.7, 0.7, 1.0])
    assert fw.inject_failure(FAILURE_UNIT_SYSTEM_MOTOR, FAILURE_TYPE_OK, 0) == MavResult.ACCEPTED
    np.testing.assert_array_equal(fw.output_scale, np.ones(4))
    out = fw.tick(imu(DT))
    np.testing.assert_array_equal(out.applied_us, out.motor_us)


def test_output_scale_is_a_copy():
    """The fault state cannot be changed through the property."""
    fw = firmware(SYS_FAILURE_EN=1)
    fw.output_scale[1] = 0.0
    np.testing.assert_array_equal(fw.output_scale, np.ones(4))


# -- excitation ----------------------------------------------------------------------


def test_excitation_off_by_default():
    """EXC_ENABLE = 0: no multisine; motor_us is the NDI's (pipelined) command."""
    fw = firmware()
    outs = [fw.tick(wobble(k)) for k in range(50)]
    for o in outs:
        np.testing.assert_array_equal(o.excitation_us, np.zeros(4))


@pytest.mark.parametrize(
    ("axes", "amplitudes"),
    [
        (1, [0, 40, 0, 40]),  # roll: plus-frame motors 2 and 4
        (2, [40, 0, 40, 0]),  # pitch: motors 1 and 3
        (3, [40, 40, 40, 40]),
        (4, [60, 60, 60, 60]),  # yaw: every motor, at EXC_AMP_Y
        (5, [60, 60, 60, 60]),  # the larger amplitude wins where axes share a motor
        (7, [60, 60, 60, 60]),
    ],
)
def test_excitation_amplitudes_follow_exc_axes(axes, amplitudes):
    """Per-motor amplitude (us) from EXC_AXES, EXC_AMP_RP (40) and EXC_AMP_Y (60)."""
    fw = firmware(EXC_AXES=axes)
    np.testing.assert_array_equal(fw.excitation_amplitudes_us(), amplitudes)


def test_excitation_amplitudes_follow_the_amplitude_parameters():
    """EXC_AMP_RP / EXC_AMP_Y set the amplitudes (pitch + yaw: 25 on 1, 3; 10 on 2, 4)."""
    fw = firmware(EXC_AXES=1, EXC_AMP_RP=25.0)
    np.testing.assert_array_equal(fw.excitation_amplitudes_us(), [0, 25, 0, 25])
    fw.params.set("EXC_AXES", 6)
    fw.params.set("EXC_AMP_Y", 10.0)
    np.testing.assert_array_equal(fw.excitation_amplitudes_us(), [25, 10, 25, 10])


def test_excitation_is_the_design_scaled_per_motor():
    """EXC_ENABLE = 1 (roll only): the added signal is the design's unit multisine
    from the enabling tick, times [0, 40, 0, 40]; it starts near zero and reaches
    its amplitude over a period."""
    fw = firmware(EXC_AXES=1)
    for k in range(10):
        fw.tick(imu(k * DT))
    fw.params.set("EXC_ENABLE", 1)
    t0 = 10 * DT
    design = fw.excitation_design
    period = int(round(design.period_s / DT))
    outs = [fw.tick(imu(t0 + k * DT)) for k in range(period)]
    exc = np.array([o.excitation_us for o in outs])
    expected = design.signals(np.arange(period) * DT) * np.array([0, 40, 0, 40])
    np.testing.assert_allclose(exc, expected, atol=1e-9)
    np.testing.assert_array_equal(exc[:, [0, 2]], 0.0)
    assert np.all(np.abs(exc[0]) < 1e-6)  # starts at zero
    assert np.all(np.abs(exc[1]) < 0.2 * 40)  # ... and near zero one tick later
    np.testing.assert_allclose(np.abs(exc[:, [1, 3]]).max(axis=0), 40.0, rtol=0.01)
    # the excited motors' signals are orthogonal over a period (disjoint harmonics)
    assert abs(exc[:, 1] @ exc[:, 3]) < 1e-6 * (exc[:, 1] @ exc[:, 1])


def test_excitation_reaches_the_motors_and_restarts_at_zero():
    """The excitation is part of the nominal command; switching it off and on again
    restarts the multisine at its zero start."""
    fw = firmware(EXC_ENABLE=1)
    outs = [fw.tick(imu(k * DT)) for k in range(200)]
    for prev, cur in zip(outs, outs[1:], strict=False):
        np.testing.assert_allclose(cur.motor_us,
                                   np.clip(prev.ndi.motor_us + prev.excitation_us, 1000, 2000))
    assert np.abs(outs[-1].excitation_us).max() > 5.0
    fw.params.set("EXC_ENABLE", 0)
    np.testing.assert_array_equal(fw.tick(imu(2.0)).excitation_us, 0.0)
    fw.params.set("EXC_ENABLE", 1)
    assert np.all(np.abs(fw.tick(imu(2.01)).excitation_us) < 1e-6)


# -- parameters into the NDI -------------------------------------------------------


def test_committed_model_reaches_the_ndi_on_the_next_tick():
    """A staged model does not reach the NDI; after NDI_COMMIT = 1 it does, on the next
    tick, all of it at once."""
    fw = firmware()
    fw.tick(imu(0.0))
    fw.params.set("NDI_BR", -0.080)
    fw.params.set("NDI_CR", 0.070)
    for k in range(1, 4):
        fw.tick(imu(k * DT))
        assert fw.ndi.params.value(MODEL, "Br") == -0.095  # staged only
    assert fw.params.set("NDI_COMMIT", 1).accepted
    assert fw.ndi.params.value(MODEL, "Br") == -0.095  # not before the tick
    fw.tick(imu(4 * DT))
    assert fw.ndi.params.value(MODEL, "Br") == -0.080
    assert fw.ndi.params.value(MODEL, "Cr") == 0.070
    assert fw.ndi.params.value(MODEL, "Bp") == -0.075


def test_refused_commit_leaves_the_ndi_alone():
    """A refused commit (wrong-sign Br) changes nothing the NDI flies, including a model
    adopted since the last commit (regression: a refused commit used to re-apply the
    last committed model over the adopted one)."""
    fw = firmware()
    fw.tick(imu(0.0))
    fw.params.set("NDI_CR", 0.080)
    fw.params.set("NDI_COMMIT", 1)
    fw.tick(imu(DT))
    assert fw.ndi.params.value(MODEL, "Cr") == 0.080
    adopted = fw.ndi.params.with_values(MODEL, {"Br": -0.070})  # as FTR_ADAPT would
    assert fw.ndi.adopt_model(adopted)
    fw.params.set("NDI_BR", 0.095)
    assert fw.params.set("NDI_COMMIT", 1).value == 0.0
    for k in range(2, 5):
        fw.tick(imu(k * DT))
    assert fw.ndi.params.value(MODEL, "Br") == -0.070
    assert fw.ndi.params.value(MODEL, "Cr") == 0.080
    # a good commit afterwards still lands
    fw.params.set("NDI_BR", -0.090)
    assert fw.params.set("NDI_COMMIT", 1).accepted and fw.params.commits == 2
    fw.tick(imu(5 * DT))
    assert fw.ndi.params.value(MODEL, "Br") == -0.090


def test_gains_reach_the_ndi():
    """The NDI flies the NDI_K* parameters (from the first tick: the store's defaults
    64 / 14.4 replace NdiGains' 36 / 9.6) and follows a change on the next tick."""
    fw = Firmware(initial_model=PAPER_TRUTH, gains=NdiGains())
    assert fw.ndi.gains.kp_rp == 36.0
    fw.tick(imu(0.0))
    g = fw.ndi.gains
    assert (g.kp_rp, g.kd_rp, g.kp_yaw, g.kd_yaw, g.ki_rp, g.ki_yaw) == (
        64.0, 14.4, 4.0, 3.6, 40.0, 2.0)
    for name, value in [("NDI_KP_RP", 49.0), ("NDI_KD_RP", 11.0), ("NDI_KP_Y", 2.5),
                        ("NDI_KD_Y", 2.0), ("NDI_KI_RP", 0.0), ("NDI_KI_Y", 1.0)]:
        assert fw.params.set(name, value).accepted
    fw.tick(imu(DT))
    g = fw.ndi.gains
    assert (g.kp_rp, g.kd_rp, g.kp_yaw, g.kd_yaw, g.ki_rp, g.ki_yaw) == (
        49.0, 11.0, 2.5, 2.0, 0.0, 1.0)
    assert g.hover_us == NdiGains().hover_us  # the rest of NdiGains is kept


def test_roll_gain_changes_the_roll_demand():
    """Kp_rp enters v_phi = Kp (phi_des - phi) + ...: at roll = 0.1 rad, no rates and
    no integral yet, the virtual input is -Kp * 0.1 (eqs. 8-9)."""
    fw = firmware(NDI_KI_RP=0.0)
    out = fw.tick(imu(0.0, roll=0.1))
    assert out.ndi.virtual_input[0] == pytest.approx(-64.0 * 0.1)
    fw.params.set("NDI_KP_RP", 100.0)
    out = fw.tick(imu(DT, roll=0.1))
    assert out.ndi.virtual_input[0] == pytest.approx(-100.0 * 0.1)


# -- one-tick pipeline ---------------------------------------------------------------


def test_command_written_is_the_one_computed_the_tick_before():
    """Tick k writes (and reports) what tick k-1 computed: NDI + excitation, clipped;
    the first tick writes its own."""
    fw = firmware(EXC_ENABLE=1)
    outs = [fw.tick(wobble(k)) for k in range(300)]
    first = outs[0]
    np.testing.assert_allclose(first.motor_us, first.ndi.motor_us + first.excitation_us)
    moved = 0
    for prev, cur in zip(outs, outs[1:], strict=False):
        computed_before = np.clip(prev.ndi.motor_us + prev.excitation_us, 1000.0, 2000.0)
        np.testing.assert_array_equal(cur.motor_us, computed_before)
        computed_now = np.clip(cur.ndi.motor_us + cur.excitation_us, 1000.0, 2000.0)
        moved += not np.allclose(cur.motor_us, computed_now)
    assert moved > 290  # the commands change every tick, so the delay is real


def test_estimator_sees_the_written_command_not_the_cut():
    """The onboard estimator's samples carry the nominal command written this tick
    (the fault acts downstream, docs/architecture.md §5)."""
    fw = firmware(SYS_FAILURE_EN=1)
    seen = []

    class Recorder:
        events: list = []

        def update(self, t, sample, reference=None):
            seen.append((t, np.array(sample)))

        def estimates(self):
            return []

    fw.start_estimation()
    fw._estimator = Recorder()  # the firmware's sample stream, observed
    fw.inject_failure(FAILURE_UNIT_SYSTEM_MOTOR, FAILURE_TYPE_WRONG, 2)
    outs = [fw.tick(wobble(k)) for k in range(10)]
    assert len(seen) == 10
    for out, (t, sample) in zip(outs, seen, strict=True):
        assert t == out.t
        np.testing.assert_array_equal(sample[:3], out.gyro_rad_s)
        np.testing.assert_array_equal(sample[3:], out.motor_us)
        assert sample[4] != out.applied_us[1]


# -- serial link ---------------------------------------------------------------------


def test_serial_link_ideal_delivers_at_once_in_order():
    """No delay, no drops: every packet on the same tick, in order, once."""
    link = SerialLink(SerialLinkConfig(), np.random.default_rng(0))
    for k in range(5):
        link.send(k * DT, k)
    assert link.receive(4 * DT) == [0, 1, 2, 3, 4]
    assert link.receive(1.0) == []


def test_serial_link_delay():
    """A packet sent at t arrives at t + delay, not before."""
    link = SerialLink(SerialLinkConfig(delay_s=1.0), np.random.default_rng(0))
    link.send(0.0, "a")
    link.send(0.5, "b")
    assert link.receive(0.999) == []
    assert link.receive(1.0) == ["a"]
    assert link.receive(1.49) == []
    assert link.receive(1.5) == ["b"]


def test_serial_link_drop_probability():
    """Drops occur at the configured rate: 20000 packets at p = 0.2 give a dropped
    fraction within 4 standard errors (0.011) of 0.2, and the rest arrive."""
    p, n = 0.2, 20000
    link = SerialLink(SerialLinkConfig(drop_probability=p), np.random.default_rng(1))
    for k in range(n):
        link.send(k * DT, k)
    delivered = link.receive(n * DT)
    assert link.dropped + len(delivered) == n
    assert abs(link.dropped / n - p) < 4 * np.sqrt(p * (1 - p) / n)
    assert delivered == sorted(delivered)  # no jitter: order kept
    # and the drops are not bunched: about p of each quarter of the stream is lost
    kept = np.zeros(n, dtype=bool)
    kept[delivered] = True
    for quarter in np.split(kept, 4):
        assert abs(1 - quarter.mean() - p) < 4 * np.sqrt(p * (1 - p) / quarter.size)


def test_serial_link_delivers_by_arrival_time():
    """With jitter larger than the send interval, packets are delivered in order of
    arrival (t + delay + jitter), some overtaking earlier ones, each on the first
    receive() at or after its arrival."""
    delay, jitter = 0.2, 0.05
    link = SerialLink(SerialLinkConfig(delay_s=delay, jitter_s=jitter),
                      np.random.default_rng(7))
    replay = np.random.default_rng(7)  # the same stream: the arrivals the link draws
    arrivals = {}
    delivered = []
    for k in range(500):
        t = k * DT
        link.send(t, k)
        arrivals[k] = t + delay + replay.uniform(0, jitter)
        for got in link.receive(t):
            assert arrivals[got] <= t + 1e-12
            assert arrivals[got] > t - DT  # not late: the first receive after arrival
            delivered.append(got)
    assert delivered == sorted(delivered, key=lambda k: arrivals[k])
    overtaken = sum(a > b for a, b in zip(delivered, delivered[1:], strict=False))
    assert overtaken > 50


def test_serial_link_config_is_checked():
    """Negative delay or jitter, drop probability outside [0, 1): refused at construction."""
    for bad in ({"delay_s": -0.1}, {"jitter_s": -1.0}, {"drop_probability": 1.0},
                {"drop_probability": -0.1}):
        with pytest.raises(ValueError, match="serial link: delay, jitter >= 0 and drop"):
            SerialLinkConfig(**bad)


# -- gyro low-pass -------------------------------------------------------------------


def _gain(filt: LowPass2, f_hz: float, fs_hz: float, n: int = 4000) -> float:
    """Steady-state amplitude ratio of the filter to a unit sine (least-squares fit of
    a sine and a cosine over the second half)."""
    t = np.arange(n) / fs_hz
    x = np.sin(2 * np.pi * f_hz * t)
    y = np.array([filt.update(np.array([v]))[0] for v in x])
    half = slice(n // 2, n)
    basis = np.column_stack([np.sin(2 * np.pi * f_hz * t[half]),
                             np.cos(2 * np.pi * f_hz * t[half])])
    coef, *_ = np.linalg.lstsq(basis, y[half], rcond=None)
    return float(np.hypot(*coef))


def test_lowpass_matches_scipy_butterworth():
    """Coefficients equal scipy's 2nd-order Butterworth (bilinear, pre-warped)."""
    for fc, fs in [(30.0, 100.0), (10.0, 100.0), (5.0, 400.0)]:
        f = LowPass2(fc, fs)
        b, a = scipy.signal.butter(2, fc, fs=fs)
        np.testing.assert_allclose(f.b, b, rtol=1e-12)
        np.testing.assert_allclose(np.r_[1.0, f.a], a, rtol=1e-12, atol=1e-15)


def test_lowpass_unit_dc_gain_and_no_start_transient():
    """A constant passes unchanged from the first sample (state starts at the input,
    so a gyro bias gives no start-up kick); a step settles to the new level."""
    f = LowPass2(30.0, 100.0)
    for _ in range(20):
        y = f.update(np.array([0.3, -0.2, 0.01]))
        np.testing.assert_allclose(y, [0.3, -0.2, 0.01], rtol=1e-12)
    f = LowPass2(10.0, 100.0)
    f.update(np.zeros(3))
    for _ in range(200):
        y = f.update(np.ones(3))
    np.testing.assert_allclose(y, 1.0, rtol=1e-9)


@pytest.mark.parametrize(("fc", "fs"), [(30.0, 100.0), (10.0, 100.0)])
def test_lowpass_frequency_response(fc, fs):
    """-3 dB at the cutoff, ~1 well below it, and the Butterworth roll-off above."""
    assert _gain(LowPass2(fc, fs), fc, fs) == pytest.approx(1 / np.sqrt(2), rel=2e-3)
    assert _gain(LowPass2(fc, fs), 0.1 * fc, fs) == pytest.approx(1.0, abs=2e-3)
    # analogue Butterworth |H| = 1/sqrt(1 + (f/fc)^4) at the pre-warped frequency
    f_test = 0.5 * fc
    warp = np.tan(np.pi * f_test / fs) / np.tan(np.pi * fc / fs)
    assert _gain(LowPass2(fc, fs), f_test, fs) == pytest.approx(1 / np.sqrt(1 + warp**4),
                                                                rel=2e-3)
    assert _gain(LowPass2(fc, fs), 0.45 * fs, fs) < 0.2


def test_lowpass_axes_are_independent_and_nan_passes_through():
    """Each axis is filtered alone; a NaN sample is passed on (the NDI flags it) and
    leaves the filter state clean."""
    f = LowPass2(30.0, 100.0)
    g = LowPass2(30.0, 100.0)
    rng = np.random.default_rng(0)
    x = rng.normal(size=(50, 3))
    for k in range(50):
        y = f.update(x[k])
        if k == 25:
            bad = f.update(np.array([np.nan, 0.0, 0.0]))
            assert np.isnan(bad[0])
        assert y[1] == pytest.approx(g.update(x[k])[1])
    with pytest.raises(ValueError, match="gyro filter cutoff must be between 0 and Nyquist"):
        LowPass2(60.0, 100.0)


# -- FTR_ADAPT gate ------------------------------------------------------------------


def _estimate(axis: str, params: tuple[str, ...], values, sigmas, status="ok"):
    return AxisEstimate(axis, 1.0, params, values, sigmas, status, 1.0, 0.1)


def test_adapt_gate_on_hand_made_estimates():
    """The gate alone: an axis's motor terms are adopted together only when every one
    is tight (2 sigma < 10 % of the value) and the status is ok, or, when the data
    reject the flown model (a term > 3 sigma from it), every one within 30 %; a loose
    damping term is not adopted; a model failing check_model is never adopted."""
    fw = firmware()
    start = fw.ndi.params
    roll = ("Ar", "Br", "Cr")
    # agrees with the flown model (-0.095, 0.087), Cr loose (2 sigma 12 %): nothing
    fw._adapt([_estimate("roll", roll, [-0.4, -0.094, 0.086], [0.01, 0.001, 0.005])])
    assert fw.ndi.params is start and fw.adoptions == 0
    # rejects the flown model but Cr looser than 30 % (2 sigma 33 %): nothing
    fw._adapt([_estimate("roll", roll, [-0.4, -0.06, 0.06], [0.01, 0.001, 0.01])])
    assert fw.ndi.params is start and fw.adoptions == 0
    # rejects the flown model, every motor term within 30 % (Cr 17 %): adopted
    fw._adapt([_estimate("roll", roll, [-0.9, -0.06, 0.06], [0.2, 0.001, 0.005])])
    assert fw.adoptions == 1 and fw.ndi.params.value(MODEL, "Cr") == 0.06
    # the read-backs show what is flown, without a commit
    assert fw.params.get("NDI_CR") == 0.06 and fw.params.get("NDI_BR") == -0.06
    assert fw.params.committed_model is fw.ndi.params and fw.params.commits == 0
    fw.ndi.adopt_model(start)  # back to the benchmark for the cases below
    start = fw.ndi.params
    fw.adoptions = 0
    # tight but not ok: nothing
    fw._adapt([_estimate("roll", roll, [-0.4, -0.06, 0.06], [0.01, 0.001, 0.001],
                         status="unexcited")])
    assert fw.ndi.params is start
    # tight motors, loose damping (2 sigma 0.4 > 0.3): motors adopted, damping kept
    fw._adapt([_estimate("roll", roll, [-0.9, -0.06, 0.06], [0.2, 0.001, 0.001])])
    assert fw.adoptions == 1
    assert fw.ndi.params.value(MODEL, "Br") == -0.06
    assert fw.ndi.params.value(MODEL, "Cr") == 0.06
    assert fw.ndi.params.value(MODEL, "Ar") == -0.36
    # tight damping too: adopted; pitch untouched
    fw._adapt([_estimate("roll", roll, [-0.5, -0.07, 0.07], [0.1, 0.001, 0.001])])
    assert fw.ndi.params.value(MODEL, "Ar") == -0.5
    assert fw.ndi.params.value(MODEL, "Bp") == -0.075
    # tight but the wrong sign: check_model refuses, nothing changes
    before = fw.ndi.params
    fw._adapt([_estimate("roll", roll, [-0.5, +0.07, 0.07], [0.1, 0.001, 0.001])])
    assert fw.ndi.params is before and fw.adoptions == 2


def _liftoff(v: SimulatedVehicle) -> None:
    for _ in range(500):
        v.step()
        if v.plant.state.position_ned_m[2] < -0.05:
            return
    raise AssertionError("no lift-off")


def test_ftr_adapt_gate_in_flight():
    """Vehicle whose NDI starts at half the true B, excited hover, onboard FTR on.
    With FTR_ADAPT = 0 the NDI model never changes (4 s); with 1 it is adopted only
    when the published estimate passes the gate, and within 6 s every roll/pitch B term the
    NDI flies is within 10 % of the truth."""
    half = PAPER_TRUTH.scaled_effectiveness(0.5)
    v = SimulatedVehicle(seed=0, initial_model=half, param_overrides={"EXC_ENABLE": 1})
    fw = v.firmware
    _liftoff(v)
    fw.start_estimation()
    for _ in range(400):
        v.step()
    assert fw.estimates and all(e.ok for e in fw.estimates[:2])  # there was something
    assert fw.adoptions == 0
    np.testing.assert_array_equal(fw.ndi.params.effectiveness, half.effectiveness)

    fw.params.set("FTR_ADAPT", 1)
    truth = v.true_model()
    terms = ("Br", "Cr", "Bp", "Cp")
    for _ in range(600):
        before = fw.ndi.params
        v.step()
        after = fw.ndi.params
        if after is before:
            continue
        # an adoption: every roll/pitch motor term the NDI now flies is one the
        # estimator published with 2 sigma under 10 % of its value, or under 30 % with
        # the flown value rejected (> 3 sigma away) for some term of that axis
        published = {}
        for e in fw.estimates:
            for p, val, sd in zip(e.parameters, e.values, e.sigmas, strict=True):
                published[p] = (val, sd)
        for p in terms:
            new = after.value(MODEL, p)
            if new != before.value(MODEL, p):
                val, sd = published[p]
                axis_terms = [q for q in terms if q[1] == p[1]]
                rejected = any(abs(published[q][0] - before.value(MODEL, q))
                               > 3 * published[q][1] for q in axis_terms)
                bound = 0.3 if rejected else 0.1
                assert new == val and 2 * sd < bound * abs(val), p
    assert fw.adoptions > 0
    errors = {p: fw.ndi.params.value(MODEL, p) / truth.value(MODEL, p) - 1 for p in terms}
    assert all(abs(e) < 0.10 for e in errors.values()), errors


@pytest.mark.parametrize("delay_ticks", [0, 1, 3])
def test_the_controller_sees_a_gyro_step_after_the_sensor_delay(delay_ticks):
    """A roll-rate step at tick 10 first moves the commands written at tick
    11 + delay: one tick of output pipeline plus the sensing pipeline."""
    fw = Firmware(initial_model=PAPER_TRUTH,
                  config=FirmwareConfig(sensor_delay_ticks=delay_ticks))
    written = [fw.tick(imu(0.01 * k, p=0.5 if k >= 10 else 0.0)).motor_us for k in range(20)]
    moved = [k for k in range(1, 20)
             if not np.allclose(written[k], written[k - 1], atol=1e-6)]
    assert moved[0] == 11 + delay_ticks, moved


@pytest.mark.parametrize("bad", [-1, 1.5])
def test_a_bad_sensor_delay_is_refused(bad):
    with pytest.raises(ValueError, match="sensor_delay_ticks"):
        FirmwareConfig(sensor_delay_ticks=bad)


# -- arming -----------------------------------------------------------------------------
def test_disarmed_the_motors_idle_without_excitation_and_arming_starts_afresh():
    """Disarmed: every motor at the zero-thrust command, no multisine even with
    EXC_ENABLE = 1, and the NDI's integrals cleared; armed again, it flies."""
    fw = Firmware(initial_model=PAPER_TRUTH, config=FirmwareConfig(armed=False),
                  param_overrides={"EXC_ENABLE": 1})
    for k in range(20):
        out = fw.tick(imu(k * DT, roll=0.1))
    np.testing.assert_array_equal(out.motor_us, [1000.0] * 4)
    np.testing.assert_array_equal(out.excitation_us, 0.0)
    assert fw.excitation_reference_t is None
    assert fw.arm(True) == 0 and fw.armed
    fw.tick(imu(20 * DT, roll=0.1))
    out = fw.tick(imu(21 * DT, roll=0.1))
    assert out.motor_us.min() > 1200.0  # lifting, correcting the roll
    assert fw.arm(False) == 2  # at 1 m: refused
    assert fw.arm(False, 21196) == 0 and not fw.armed  # forced


def test_set_mode_knows_the_contracts_modes_only():
    fw = firmware()
    assert fw.set_mode(1) == 0 and fw.mode == 1
    assert fw.set_mode(7) == 2 and fw.mode == 1
    assert fw.set_mode(0) == 0 and fw.mode == 0


def test_an_excitation_that_cannot_be_flown_is_refused_and_the_vehicle_flies_on():
    """Each shape parameter in its range, together too few harmonics for the four
    motors (before: accepted, and the next tick raised out of the flight loop) or more
    than the estimators take: refused with the reason, the excitation unchanged."""
    vehicle = SimulatedVehicle(seed=0, param_overrides={"EXC_ENABLE": 1})
    params = vehicle.firmware.params
    for _ in range(50):
        vehicle.step()
    narrow = params.set("EXC_FMIN", 1.45)
    assert not narrow.accepted and "fewer than the 4 inputs" in narrow.message
    assert params.set("EXC_PERIOD", 60.0).accepted
    wide = params.set("EXC_FMAX", 10.0)
    assert not wide.accepted and "at most 200" in wide.message
    assert (params.get("EXC_FMIN"), params.get("EXC_FMAX")) == (0.1, 1.5)
    assert params.set("EXC_PERIOD", 10.0).accepted  # (a 60 s design takes seconds)
    for _ in range(50):
        vehicle.step()


def test_a_new_period_or_forgetting_factor_rebuilds_the_onboard_estimator():
    """The onboard fit's bins are the multisine's harmonics and its window FTR_LAMBDA:
    a new period gives new bins, a new FTR_LAMBDA a new window (each a fresh fit)."""
    vehicle = SimulatedVehicle(seed=0, param_overrides={"EXC_ENABLE": 1})
    firmware = vehicle.firmware
    firmware.start_estimation()
    for _ in range(20):
        vehicle.step()
    first = firmware._estimator
    assert len(first.config.frequencies_hz) == 15  # 0.1-1.5 Hz over 10 s
    assert firmware.params.set("EXC_PERIOD", 20.0).accepted
    vehicle.step()
    assert firmware._estimator is not first
    assert firmware._estimator.config.frequencies_hz == firmware.estimator_config().frequencies_hz
    assert len(firmware._estimator.config.frequencies_hz) == 29
    second = firmware._estimator
    assert firmware.params.set("FTR_LAMBDA", 0.995).accepted
    vehicle.step()
    assert firmware._estimator is not second
    assert firmware._estimator.config.forgetting == pytest.approx(0.995, rel=1e-12)
