"""SampleAssembler against known truth: pairing, ordering, drops, wrap and reboot."""

import dataclasses

import numpy as np
import pytest

from gcs.telemetry.samples import (
    SERVO_TIME_MODULUS,
    AssemblerStats,
    Sample,
    SampleAssembler,
)

DT_US = 10_000  # 100 Hz


def truth(n, t0_us=1_000_000, seed=0):
    """n ticks: (time_us, gyro (3,), servo (4,)) with distinct values."""
    rng = np.random.default_rng(seed)
    times = t0_us + DT_US * np.arange(n)
    gyro = rng.uniform(-2.0, 2.0, size=(n, 3))
    servo = rng.integers(1100, 1900, size=(n, 4)).astype(float)
    return [(int(t), g, s) for t, g, s in zip(times, gyro, servo, strict=True)]


def imu(t_us, g):
    return ("imu", t_us, g)


def servo(t_us, s):
    return ("servo", t_us % SERVO_TIME_MODULUS, s)


def messages(ticks, servo_first=False):
    out = []
    for t, g, s in ticks:
        pair = [imu(t, g), servo(t, s)]
        out += pair[::-1] if servo_first else pair
    return out


def feed(asm, msgs, flush=True):
    out = []
    for kind, t, v in msgs:
        out += asm.add_imu(t, v) if kind == "imu" else asm.add_servo(t, v)
    if flush:
        out += asm.flush()
    return out


def assert_equal_truth(samples, ticks):
    assert [s.t_s for s in samples] == [t / 1e6 for t, _, _ in ticks]
    for sample, (_, g, s) in zip(samples, ticks, strict=True):
        np.testing.assert_array_equal(sample.signals, np.concatenate((g, s)))


# -- Sample ---------------------------------------------------------------------------


def test_sample_is_frozen_checked_and_read_only():
    s = Sample(1.5, [0.1, 0.2, 0.3, 1500, 1500, 1500, 1500])
    assert s.signals.dtype == np.float64 and not s.signals.flags.writeable
    np.testing.assert_array_equal(s.rates_rad_s, [0.1, 0.2, 0.3])
    np.testing.assert_array_equal(s.motors_us, [1500] * 4)
    with pytest.raises(dataclasses.FrozenInstanceError, match="cannot assign to field 't_s'"):
        s.t_s = 2.0
    with pytest.raises(ValueError, match="read-only"):
        s.signals[0] = 1.0
    with pytest.raises(ValueError, match="shape"):
        Sample(0.0, np.zeros(6))
    with pytest.raises(ValueError, match="finite"):
        Sample(0.0, [np.nan] + [1500.0] * 6)
    with pytest.raises(ValueError, match="finite"):
        Sample(np.inf, np.zeros(7))


def test_sample_copies_its_input():
    signals = np.ones(7)
    s = Sample(0.0, signals)
    signals[0] = 5.0
    assert s.signals[0] == 1.0


@pytest.mark.parametrize("kwargs, message", [
    ({"max_wait_s": -0.1}, "max_wait_s must be a finite number >= 0, got -0.1"),
    ({"max_reorder_s": float("nan")}, "max_reorder_s must be a finite number >= 0, got nan"),
    ({"max_wait_s": "1"}, "max_wait_s must be a finite number >= 0, got '1'"),
    # not below the reboot jump
    ({"max_reorder_s": 2.0}, "reboot_jump_s must exceed max_wait_s and max_reorder_s"),
])
def test_bad_config_is_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        SampleAssembler(**kwargs)


# -- pairing and order ----------------------------------------------------------------


@pytest.mark.parametrize("servo_first", [False, True])
def test_in_order_pairs(servo_first):
    ticks = truth(50)
    asm = SampleAssembler()
    out = feed(asm, messages(ticks, servo_first), flush=False)
    # Held back only by the reorder window (50 ms = 5 ticks) at the end.
    assert_equal_truth(out, ticks[: len(out)])
    assert len(out) >= len(ticks) - 6
    out += asm.flush()
    assert_equal_truth(out, ticks)
    assert asm.stats == AssemblerStats(emitted=50)


def test_zero_windows_emit_at_once():
    ticks = truth(5)
    asm = SampleAssembler(max_wait_s=0.0, max_reorder_s=0.0)
    got = []
    for i, (t, g, s) in enumerate(ticks):
        got += asm.add_imu(t, g)
        # Each pair is final as soon as the next tick's first half has arrived.
        assert len(got) == i
        got += asm.add_servo(t % SERVO_TIME_MODULUS, s)
    assert_equal_truth(got + asm.flush(), ticks)


def test_reordered_halves_and_ticks():
    ticks = truth(6)
    m = messages(ticks)
    # tick 1 before tick 0, servo before imu within tick 3, tick 5's servo before tick 4.
    order = [2, 3, 0, 1, 4, 7, 6, 11, 8, 9, 10]
    out = feed(SampleAssembler(), [m[i] for i in order] + [m[5]])
    assert_equal_truth(out, ticks)


def test_shuffles_within_the_reorder_window_give_the_sorted_truth():
    """Property: any arrival order in which no message comes after one more than
    max_reorder_s newer gives exactly the truth."""
    window_s = 0.05
    for seed in range(30):
        rng = np.random.default_rng(seed)
        ticks = truth(200, seed=seed)
        msgs = messages(ticks)
        # Delay each message by a random vehicle-time amount of at most the window.
        delay_us = rng.uniform(0, window_s * 1e6, size=len(msgs))
        arrival = np.array([ticks[i // 2][0] for i in range(len(msgs))]) + delay_us
        order = np.argsort(arrival, kind="stable")
        shuffled = [msgs[i] for i in order]
        assert shuffled != msgs
        asm = SampleAssembler(max_wait_s=window_s, max_reorder_s=window_s)
        assert_equal_truth(feed(asm, shuffled), ticks)
        assert asm.stats == AssemblerStats(emitted=200), seed


# -- drops ----------------------------------------------------------------------------


def test_a_half_without_partner_is_dropped_and_counted():
    ticks = truth(20)
    m = messages(ticks)
    del m[2 * 5 + 1]  # tick 5's servo
    del m[2 * 9]  # tick 9's imu
    asm = SampleAssembler()
    out = feed(asm, m)
    assert_equal_truth(out, [tk for i, tk in enumerate(ticks) if i not in (5, 9)])
    assert asm.stats == AssemblerStats(emitted=18, dropped_unpaired=2)


def test_partner_later_than_max_wait_is_not_paired():
    ticks = truth(20)
    m = messages(ticks)
    late_servo = m.pop(1)  # tick 0's servo arrives after tick 10
    m.insert(2 * 11, late_servo)
    asm = SampleAssembler(max_wait_s=0.05, max_reorder_s=0.05)
    out = feed(asm, m)
    assert_equal_truth(out, ticks[1:])
    stats = asm.stats
    assert stats.dropped_unpaired == 1  # the imu, expired
    assert stats.dropped_late == 1  # the servo, older than the emitted samples
    assert stats.emitted == 19


def test_samples_older_than_the_last_emitted_are_late():
    ticks = truth(20)
    m = messages(ticks)
    old_tick = m[0:2]
    asm = SampleAssembler()
    out = feed(asm, m[2:] + old_tick)
    assert_equal_truth(out, ticks[1:])
    assert asm.stats == AssemblerStats(emitted=19, dropped_late=2)


def test_duplicates_are_dropped_and_counted():
    ticks = truth(20)
    m = messages(ticks)
    dup = m[:2] + m[:2] + m[2:12] + [m[11]] + m[12:]  # tick 0 twice (held), tick 5's servo
    asm = SampleAssembler()
    out = feed(asm, dup + [m[-1]])  # the last tick's servo again, at the last emitted time
    assert_equal_truth(out, ticks)
    assert asm.stats == AssemblerStats(emitted=20, dropped_duplicate=4)


def test_duplicate_after_emission_at_the_last_time():
    ticks = truth(3)
    asm = SampleAssembler()
    out = feed(asm, messages(ticks))
    t, g, _ = ticks[-1]
    assert asm.add_imu(t, g) == []
    assert_equal_truth(out, ticks)
    assert asm.stats.dropped_duplicate == 1


@pytest.mark.parametrize("bad", [
    imu(1_020_000, [np.nan, 0.0, 0.0]),
    imu(1_020_000, [0.0, np.inf, 0.0]),
    imu(1_020_000, [0.0, 0.0, 36.0]),  # |rate| > MAX_RATE_RAD_S
    imu(1_020_000, [0.0, 0.0]),  # wrong length
    imu(-5, [0.0, 0.0, 0.0]),  # negative time
    servo(1_020_000, [1500, 1500, 0, 1500]),  # 0 us: not PWM
    servo(1_020_000, [1500, 2300, 1500, 1500]),
    servo(1_020_000, [1500, 1500, 1500, np.nan]),
    ("servo", SERVO_TIME_MODULUS, [1500] * 4),  # not a uint32
    ("imu", 1.5, [0.0, 0.0, 0.0]),  # not an integer time
])
def test_bad_values_are_rejected(bad):
    ticks = truth(5)
    m = messages(ticks)
    asm = SampleAssembler()
    out = feed(asm, m[:4] + [bad] + m[4:])
    # The bad message is an extra one: it is counted, and every tick still comes through.
    stats = asm.stats
    assert stats.rejected_values == 1
    assert_equal_truth(out, ticks)
    assert stats.emitted == 5 and stats.dropped == 1


def test_rejected_half_leaves_its_partner_unpaired():
    ticks = truth(10)
    m = messages(ticks)
    t, g, _ = ticks[4]
    m[2 * 4] = imu(t, [np.nan, g[1], g[2]])
    asm = SampleAssembler()
    out = feed(asm, m)
    assert_equal_truth(out, ticks[:4] + ticks[5:])
    assert asm.stats == AssemblerStats(emitted=9, dropped_unpaired=1, rejected_values=1)


def test_range_limits_are_inclusive():
    asm = SampleAssembler()
    asm.add_imu(0, [35.0, -35.0, 0.0])
    asm.add_servo(0, [800, 2200, 1500, 1500])
    out = asm.flush()
    assert len(out) == 1 and asm.stats.rejected_values == 0


# -- clocks ---------------------------------------------------------------------------


def test_servo_time_wraps_past_2_pow_32():
    t0 = SERVO_TIME_MODULUS - 20 * DT_US  # the uint32 wraps 20 ticks in
    ticks = truth(40, t0_us=t0)
    assert ticks[-1][0] > SERVO_TIME_MODULUS
    m = messages(ticks, servo_first=True)  # servo first: unwrapped against the previous imu
    asm = SampleAssembler()
    out = feed(asm, m)
    assert_equal_truth(out, ticks)
    assert out[-1].t_s > SERVO_TIME_MODULUS / 1e6
    assert asm.stats == AssemblerStats(emitted=40)


def test_servo_before_any_imu_waits_for_the_imu_clock():
    t0 = 3 * SERVO_TIME_MODULUS + 123_000  # long after boot: the servo time has wrapped 3x
    ticks = truth(10, t0_us=t0)
    m = messages(ticks)
    m[0], m[1] = m[1], m[0]  # the very first message is a servo half
    asm = SampleAssembler()
    out = feed(asm, m)
    assert_equal_truth(out, ticks)


def test_vehicle_reboot_resets_and_counts():
    before = truth(30, t0_us=600_000_000)
    after = truth(30, t0_us=50_000, seed=1)
    asm = SampleAssembler()
    out = feed(asm, messages(before) + messages(after))
    assert_equal_truth(out, before + after)  # completed pairs are kept at the reset
    assert asm.stats == AssemblerStats(emitted=60, resets=1)
    # Time restarts at the reboot, and increases on either side.
    t = np.array([s.t_s for s in out])
    assert np.all(np.diff(t[:30]) > 0) and np.all(np.diff(t[30:]) > 0) and t[30] < t[29]


def test_reboot_seen_first_on_a_servo_half():
    before = truth(30, t0_us=600_000_000)
    after = truth(30, t0_us=50_000, seed=1)
    asm = SampleAssembler()
    out = feed(asm, messages(before) + messages(after, servo_first=True))
    assert_equal_truth(out, before + after)
    assert asm.stats.resets == 1


def test_a_small_step_back_is_late_not_a_reboot():
    ticks = truth(150)
    m = messages(ticks)
    asm = SampleAssembler()
    out = feed(asm, m + messages(ticks[50:52]))  # 1 s back: still within reboot_jump_s
    assert_equal_truth(out, ticks)
    assert asm.stats.resets == 0 and asm.stats.dropped_late == 4


def test_add_message_takes_pymavlink_messages():
    from gcs.contract.dialect import HIGHRES_IMU_GYRO_FIELDS, mavlink

    mav = mavlink.MAVLink(None, 1, 1)
    t_us = SERVO_TIME_MODULUS + 5
    m_imu = mav.highres_imu_encode(t_us, 0, 0, 0, 0.5, -0.25, 0.125, 0, 0, 0, 0, 0, 0, 0,
                                   HIGHRES_IMU_GYRO_FIELDS)
    m_servo = mav.servo_output_raw_encode(t_us % SERVO_TIME_MODULUS, 0, 1100, 1200, 1300, 1400,
                                          0, 0, 0, 0)
    m_other = mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, 0, 0, 0, 0)
    asm = SampleAssembler()
    assert asm.add_message(m_other) == []
    assert asm.add_message(m_imu) == [] and asm.add_message(m_servo) == []
    (s,) = asm.flush()
    assert s.t_s == t_us / 1e6
    np.testing.assert_array_equal(s.signals, [0.5, -0.25, 0.125, 1100, 1200, 1300, 1400])


def test_memory_stays_bounded_on_one_sided_streams():
    asm = SampleAssembler()
    for t, g, _ in truth(1000):
        asm.add_imu(t, g)
    assert asm.pending <= 6
    assert asm.stats.dropped_unpaired >= 994
    servo_only = SampleAssembler()  # e.g. a vehicle that sends no HIGHRES_IMU
    for t, _, s in truth(1000, t0_us=2**32 - 5000):
        servo_only.add_servo(t % SERVO_TIME_MODULUS, s)
    assert servo_only.pending <= 6
    assert servo_only.stats.dropped_unpaired >= 994


def test_one_spoofed_far_future_packet_moves_nothing():
    ticks = truth(60)
    m = messages(ticks)
    spoof = messages(truth(1, t0_us=2**63 - 1_000_000))
    asm = SampleAssembler()
    out = feed(asm, m[:60] + spoof + m[60:])
    assert_equal_truth(out, ticks)
    assert asm.stats.resets == 0 and asm.stats.rejected_jumps == 2


def test_a_lasting_clock_jump_forward_is_followed():
    before = truth(30, t0_us=1_000_000)
    after = truth(30, t0_us=3_600_000_000, seed=2)  # the vehicle's clock jumped an hour
    asm = SampleAssembler()
    out = feed(asm, messages(before) + messages(after))
    assert_equal_truth(out, before + after)
    assert asm.stats.resets == 1 and asm.stats.rejected_jumps == 0


def test_a_spoofed_first_packet_cannot_hold_the_real_stream():
    """The very first sample is a spoof from far in the future; the vehicle's real
    stream follows. The IMU halves' whole times decide: the stream is taken within a
    few ticks, every real sample from then on comes out."""
    spoof = truth(1, t0_us=9_000_000_000_000_000_000)  # about 2**63 us
    real = truth(50, t0_us=10_000)
    asm = SampleAssembler()
    out = feed(asm, messages(spoof) + messages(real))
    assert_equal_truth(out, real)  # the spoof never comes out; every real sample does
    assert asm.stats.resets == 1 and asm.stats.rejected_jumps == 1
