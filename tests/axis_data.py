"""Simulated single-axis flight data with known parameters, for the estimator tests.

roll: p_dot = Ar*p + Br*(u2 - trim) + Cr*(u4 - trim) + D + w(t)

with independent sum-of-sines excitation on u2 and u4 (disjoint harmonics of 1/T, so
the two motors are not collinear), a PD-like feedback from p and roll angle (the
vehicle is flown closed loop), white equation noise w, gyro noise and bias, uneven
sample times and dropped samples.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

AR, BR, CR = -0.36, -0.095, 0.087
TRUTH = {"Ar": AR, "Br": BR, "Cr": CR}
HARMONICS_U2 = (1, 3, 5, 7, 9, 11, 13, 15)
HARMONICS_U4 = (2, 4, 6, 8, 10, 12, 14)


@dataclass
class AxisRecord:
    t: np.ndarray  # (N,) s
    signals: np.ndarray  # (N, 7) p, q, r, u1..u4
    p_dot: np.ndarray  # (N,) true angular acceleration at t


def roll_record(
    seed: int,
    duration_s: float = 30.0,
    dt: float = 0.01,
    jitter: float = 0.2,
    drop: float = 0.1,
    amplitude_us: float = 40.0,
    process_noise: float = 0.3,
    gyro_noise: float = 0.002,
    gyro_bias: float = 0.01,
    trim_us: float = 1500.0,
    bias_accel: float = 0.05,
    period_s: float = 10.0,
    excite: bool = True,
    substeps: int = 10,
) -> AxisRecord:
    """Integrate the linear roll axis finely, then sample it unevenly."""
    rng = np.random.default_rng(seed)
    h = dt / substeps
    n = int(round(duration_s / dt))
    f0 = 1.0 / period_s
    ph2 = rng.uniform(0, 2 * np.pi, len(HARMONICS_U2))
    ph4 = rng.uniform(0, 2 * np.pi, len(HARMONICS_U4))

    def excitation(t: float) -> tuple[float, float]:
        if not excite:
            return 0.0, 0.0
        e2 = sum(np.sin(2 * np.pi * k * f0 * t + p) for k, p in zip(HARMONICS_U2, ph2, strict=True))
        e4 = sum(np.sin(2 * np.pi * k * f0 * t + p) for k, p in zip(HARMONICS_U4, ph4, strict=True))
        return amplitude_us * e2 / 3.0, amplitude_us * e4 / 3.0

    # Sample instants: nominal grid with jitter; then drop some.
    t_nom = np.arange(n) * dt + 0.37
    t_samp = t_nom + rng.uniform(-jitter, jitter, n) * dt
    keep = rng.uniform(size=n) >= drop
    keep[:6] = True
    p, phi, t = 0.0, 0.0, t_samp[0] - dt
    kp, kd = 40.0, 8.0  # rad/s^2 per rad, per rad/s (through 1/B)
    out_t, out_sig, out_pd = [], [], []
    u2 = u4 = trim_us
    for i in range(n):
        # Integrate up to the sample instant, holding the motors (zero-order hold).
        while t < t_samp[i] - 1e-12:
            step = min(h, t_samp[i] - t)
            w = process_noise * rng.standard_normal() / np.sqrt(step / dt)
            p_dot = AR * p + BR * (u2 - trim_us) + CR * (u4 - trim_us) + bias_accel + w
            p += p_dot * step
            phi += p * step
            t += step
        p_meas = p + gyro_bias + gyro_noise * rng.standard_normal()
        # Controller: hold level, split the demand between the two motors. The
        # command computed now is applied until the next sample (zero-order hold) and
        # is what telemetry reports with this sample, as on the vehicle.
        demand = -kp * phi - kd * p_meas
        e2, e4 = excitation(t_samp[i])
        u2 = trim_us + 0.5 * demand / BR + e2
        u4 = trim_us + 0.5 * demand / CR + e4
        if keep[i]:
            out_t.append(t_samp[i])
            out_sig.append([p_meas, 0.0, 0.0, trim_us, u2, trim_us, u4])
            out_pd.append(AR * p + BR * (u2 - trim_us) + CR * (u4 - trim_us) + bias_accel)
    return AxisRecord(np.array(out_t), np.array(out_sig), np.array(out_pd))
