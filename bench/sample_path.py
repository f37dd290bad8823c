"""The station's per-sample path, piece by piece: microseconds a sample.

A station with four vehicles at 100 Hz runs ``StationSession._on_sample`` 400 times a
second on the link's receive threads; with the excitation on, each sample evaluates
the multisine at its instant (``ExcitationReference.at``) and passes through the
change-detecting estimator (``ChangeDetectingEstimator.update``), whose check against
the excitation (``ExcitationMonitor.add``: the band filter, then eq. 20) runs per
sample too. Timed here one call at a time (``perf_counter_ns``), median and mean over
a synthetic excited flight (the contract's default multisine on the hover, feedback
and noise on top; the numbers do not matter, the work per sample does), the compiled
kernels loaded first:

- ``ExcitationReference.at`` (the multisine at one instant, in us per motor);
- ``ExcitationMonitor.add`` (one monitor);
- ``ChangeDetectingEstimator.update`` with the excitation checked (every axis);
- ``StationSession._on_sample`` (the whole path: the identifier's ring, the sample
  rate, the reference, the estimator), a session on a link that is never started.

Prints figures, asserts nothing (the machine is shared: figures move by tens of %).

    python bench/sample_path.py [--seconds 60] [--quick]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import numpy as np

from gcs.contract.excitation import (
    ExcitationReference,
    estimator_config,
    excitation_amplitudes_us,
    excitation_design,
)
from gcs.controller.frames import geometry
from gcs.estimator.change import ChangeDetectingEstimator
from gcs.estimator.ftr import compile_kernels
from gcs.estimator.instrument import ExcitationMonitor
from gcs.estimator.model import plus_model
from gcs.telemetry.samples import Sample

RATE_HZ = 100.0
HOVER_US = 1500.0


def flight(seconds: float, reference: ExcitationReference) -> tuple[np.ndarray, np.ndarray]:
    """t (N,), signals (N, 7): rates answering the excitation, commands carrying it."""
    rng = np.random.default_rng(0)
    t = np.arange(0.0, seconds, 1.0 / RATE_HZ)
    excitation = reference.batch(t)
    rates = 1e-3 * excitation[:, :3] + 0.01 * rng.standard_normal((t.size, 3))
    motors = HOVER_US + excitation + 3.0 * rng.standard_normal((t.size, 4))
    return t, np.column_stack([rates, motors])


def timed(call, count: int) -> np.ndarray:
    """ns of each of ``count`` calls ``call(k)``."""
    clock = time.perf_counter_ns
    out = np.empty(count)
    for k in range(count):
        start = clock()
        call(k)
        out[k] = clock() - start
    return out


def line(label: str, ns: np.ndarray) -> None:
    print(f"  {label:<42} median {statistics.median(ns) / 1e3:6.1f} us, "
          f"mean {ns.mean() / 1e3:6.1f} us a sample")


def session_on_sample(params, config, reference, t, signals) -> np.ndarray:
    from gcs.server.session import StationSession
    from gcs.telemetry.link import Link

    link = Link("udpin:127.0.0.1:0")  # never started: nothing is sent or received
    session = StationSession(link)
    session._estimator = ChangeDetectingEstimator(session.model, config,
                                                  check_excitation=True)
    session._estimator_config = config
    session._params = dict(params)
    session._reference = reference
    samples = [Sample(float(ti), si) for ti, si in zip(t, signals, strict=True)]
    return timed(lambda k: session._on_sample(samples[k]), t.size)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0,
                        help="simulated flight, s (default 60)")
    parser.add_argument("--quick", action="store_true", help="a 5 s flight (a smoke run)")
    args = parser.parse_args()
    if args.quick:
        args.seconds = 5.0
    compile_kernels()
    params: dict[str, float] = {}  # the contract's defaults: its multisine
    config = estimator_config(params)
    model = plus_model()
    design = excitation_design(params)
    amplitudes = excitation_amplitudes_us(params, geometry("plus").torque_directions())
    reference = ExcitationReference(design, amplitudes, 0.0)
    t, signals = flight(args.seconds, reference)
    n = t.size
    print(f"== per sample, {n} samples ({args.seconds:g} s at {RATE_HZ:g} Hz), "
          f"{len(config.frequencies_hz)} bins ==")
    line("ExcitationReference.at", timed(lambda k: reference.at(t[k]), n))
    excitation = reference.batch(t)
    monitor = ExcitationMonitor(config.frequencies_hz, config.forgetting,
                                config.sample_period_s)
    motors = np.ascontiguousarray(signals[:, 3:])
    line("ExcitationMonitor.add (one monitor)",
         timed(lambda k: monitor.add(t[k], motors[k], excitation[k]), n))
    estimator = ChangeDetectingEstimator(model, config, check_excitation=True)
    line("ChangeDetectingEstimator.update (excited)",
         timed(lambda k: estimator.update(t[k], signals[k], excitation[k]), n))
    line("StationSession._on_sample (whole path)",
         session_on_sample(params, config, reference, t, signals))
    return 0


if __name__ == "__main__":
    sys.exit(main())
