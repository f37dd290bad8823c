"""Orthogonal phase-optimized multisine (gcs.estimator.multisine), and its CLI.

The figures asserted here are for the paper's design: 4 inputs, T = 10 s,
0.1-1.5 Hz, dt = 0.01 s, A = 40 us.
"""

from __future__ import annotations

import json
import math
import os
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import minimize

from gcs import cli
from gcs.estimator import multisine as ms
from gcs.estimator.multisine import design_multisine, harmonic_indices, relative_peak_factor

AMPLITUDE_US = 40.0


@pytest.fixture(scope="module")
def paper_design() -> ms.MultisineDesign:
    return design_multisine(4, 10.0, 0.1, 1.5, 0.01, AMPLITUDE_US)


def _direct_signals(d: ms.MultisineDesign, t: np.ndarray) -> np.ndarray:
    """Independent evaluation from the JSON form: u_j = sum a sin(2 pi f t + phi)."""
    doc = d.to_dict()
    out = np.zeros((t.size, d.n_inputs))
    for j, inp in enumerate(doc["inputs"]):
        for f, phi, a in zip(
            inp["frequencies_hz"], inp["phases_rad"], inp["component_amplitudes"], strict=True
        ):
            out[:, j] += a * np.sin(2.0 * math.pi * f * t + phi)
    return out


def _brute_force_min_rpf(harmonics: list[int]) -> float:
    """Lowest RPF over all phases of an equal-amplitude 4-component input.

    Independent of the module: exhaustive 10-degree grid over three phases (the
    first is fixed, a time shift removes it), then Nelder-Mead on the sampled
    peak-to-peak range from the 8 best grid points.
    """
    k = np.asarray(harmonics, dtype=float)
    assert k.size == 4
    s = np.arange(512) / 512
    g = np.deg2rad(np.arange(0, 360, 10))
    rms = math.sqrt(k.size / 2.0)
    base = np.sin(2 * np.pi * k[0] * s)
    c2 = np.sin(2 * np.pi * k[2] * s[None, :] + g[:, None])
    c3 = np.sin(2 * np.pi * k[3] * s[None, :] + g[:, None])
    candidates = []
    for a in g:
        u = (base + np.sin(2 * np.pi * k[1] * s + a))[None, None, :] + c2[:, None] + c3[None]
        ranges = (u.max(-1) - u.min(-1)).ravel()
        for i in np.argsort(ranges)[:2]:
            candidates.append((ranges[i], (a, g[i // g.size], g[i % g.size])))
    candidates.sort(key=lambda c: c[0])
    s_fine = np.arange(8192) / 8192

    def rpf(x: np.ndarray) -> float:
        u = np.sin(2 * np.pi * np.outer(s_fine, k) + np.r_[0.0, x]).sum(1)
        return (u.max() - u.min()) / (2 * math.sqrt(2) * rms)

    best = math.inf
    for _, x0 in candidates[:8]:
        r = minimize(
            rpf, np.array(x0), method="Nelder-Mead", options={"xatol": 1e-7, "fatol": 1e-9}
        )
        best = min(best, float(r.fun))
    return best


# -- harmonics ------------------------------------------------------------------------
def test_harmonics_in_band_interleaved_each_used_once(paper_design):
    d = paper_design
    expected = np.arange(1, 16)  # 0.1 .. 1.5 Hz in 0.1 Hz steps
    assert np.array_equal(np.sort(np.concatenate(d.harmonics)), expected)
    for j, k in enumerate(d.harmonics):
        assert np.array_equal(k, expected[j::4]), f"input {j + 1}: {k}"
        f = d.frequencies_hz(j)
        assert np.all((f >= d.f_min_hz - 1e-12) & (f <= d.f_max_hz + 1e-12))
    assert np.allclose(d.frequencies_hz(), expected / 10.0, rtol=0, atol=1e-15)
    assert [h.size for h in d.harmonics] == [4, 4, 4, 3]


def test_harmonic_selection_tolerates_floating_point():
    # 0.7 * 10 = 7.000000000000001 and 1.1 * 10 = 11.000000000000002
    assert np.array_equal(harmonic_indices(10.0, 0.7, 1.1), np.arange(7, 12))
    assert np.array_equal(harmonic_indices(10.0, 0.1, 1.5), np.arange(1, 16))
    assert np.array_equal(harmonic_indices(20.0, 0.125, 0.5), np.arange(3, 11))


def test_other_band_interleaves_too():
    d = design_multisine(3, period_s=20.0, f_min_hz=0.2, f_max_hz=1.0, amplitude=[40, 40, 60])
    k_all = np.arange(4, 21)
    for j in range(3):
        assert np.array_equal(d.harmonics[j], k_all[j::3])
    assert np.array_equal(np.sort(np.concatenate(d.harmonics)), k_all)


# -- orthogonality ---------------------------------------------------------------------
@pytest.mark.parametrize(
    "settings",
    [
        {"n_inputs": 4},
        {"n_inputs": 3, "period_s": 20.0, "f_min_hz": 0.2, "f_max_hz": 1.0},
        {
            "n_inputs": 2,
            "period_s": 8.0,
            "f_min_hz": 0.25,
            "f_max_hz": 2.0,
            "sample_period_s": 0.02,
        },
    ],
)
def test_inputs_orthogonal_over_one_period(settings):
    d = design_multisine(**settings, amplitude=AMPLITUDE_US)
    _, u = d.sampled()
    gram = u.T @ u
    norms = np.sqrt(np.diag(gram))
    cross = np.abs(gram / np.outer(norms, norms) - np.eye(d.n_inputs)).max()
    assert cross < 1e-6, f"max normalized cross product {cross:.2e}"


# -- relative peak factor --------------------------------------------------------------
def test_relative_peak_factor_definition():
    t = np.arange(1000) / 1000
    assert relative_peak_factor(np.sin(2 * np.pi * 3 * t)) == pytest.approx(1.0, abs=1e-12)
    square = np.where(t < 0.5, 1.0, -1.0)
    assert relative_peak_factor(square) == pytest.approx(1 / math.sqrt(2), abs=1e-12)
    with pytest.raises(ValueError, match="all-zero"):
        relative_peak_factor(np.zeros(10))
    with pytest.raises(ValueError, match="1-D"):
        relative_peak_factor(np.zeros((3, 3)))


def test_rpf_of_paper_design(paper_design):
    d = paper_design
    report = ", ".join(f"input {j + 1}: {r:.4f}" for j, r in enumerate(d.rpf))
    print(f"RPF {report}")
    _, u = d.sampled()
    t_fine = np.linspace(0.0, d.period_s, 100_000, endpoint=False)
    u_fine = d.signals(t_fine)
    for j in range(4):
        # The stored RPF is the continuous-time one; sampling can only lower it.
        assert relative_peak_factor(u_fine[:, j]) == pytest.approx(d.rpf[j], abs=1e-6), report
        assert relative_peak_factor(u[:, j]) <= d.rpf[j] + 1e-9, report
        # Better than the Schroeder start (1.41, 1.30, 1.41, 1.24 for these sets).
        k = d.harmonics[j]
        schroeder = ms._shape_rpf(k, ms.schroeder_phases(k.size))
        assert d.rpf[j] < schroeder - 0.05, report
    # Inputs 2 and 4 reach 1.1 comfortably.
    assert d.rpf[1] <= 1.1 and d.rpf[3] <= 1.1, report


@pytest.mark.parametrize("j", [0, 2])
def test_rpf_above_1p1_is_the_harmonic_sets_limit(paper_design, j):
    """Inputs 1 ({1,5,9,13}) and 3 ({3,7,11,15}) cannot reach RPF 1.1 with any phases.

    Every harmonic is = 1 (or 3) mod 4, so u(t + T/4) is the Hilbert transform of
    u(t) (up to sign): with four components the best range is wider than for the
    other inputs. An independent brute-force search finds the same minimum, above 1.1.
    """
    d = paper_design
    best_possible = _brute_force_min_rpf(d.harmonics[j].tolist())
    message = f"input {j + 1}: design {d.rpf[j]:.4f}, brute-force minimum {best_possible:.4f}"
    print(message)
    assert best_possible > 1.1, message
    assert d.rpf[j] <= best_possible + 2e-3, message


# -- start and end at zero; peak ---------------------------------------------------------
def test_starts_and_ends_at_zero(paper_design):
    d = paper_design
    t, u = d.sampled()
    end = d.signals(d.period_s)[0]
    report = "; ".join(
        f"input {j + 1}: u(0) {u[0, j]:.2e}, u(T-dt) {u[-1, j]:+.3f} "
        f"({100 * abs(u[-1, j]) / AMPLITUDE_US:.1f} %)"
        for j in range(4)
    )
    print(report)
    assert np.all(np.abs(u[0]) < 1e-9 * AMPLITUDE_US), report
    assert np.all(np.abs(end) < 1e-9 * AMPLITUDE_US), report
    # u(T - dt) = u(-dt) ~ -dt u'(0): one ordinary sample step from zero, never a jump
    # bigger than the steps the signal takes anyway. Low-RPF signals cross zero
    # steeply (inputs 2 and 4 at ~220 and ~200 us/s even at their gentlest crossing,
    # so 5.4 % and 4.9 % of A at dt = 0.01 s); inputs 1 and 3 have gentle crossings.
    steps = np.abs(np.diff(u, axis=0)).max(axis=0)
    assert np.all(np.abs(u[-1]) <= steps), report
    assert np.all(np.abs(u[-1]) < 0.06 * AMPLITUDE_US), report
    assert np.abs(u[-1, [0, 2]]).max() < 0.01 * AMPLITUDE_US, report
    assert np.all(u[1] > 0.0), "starts on a rising crossing"
    # The gentlest crossing was chosen: none is shallower than t = 0 (independent
    # slope u' = sum a w cos(w t + phi), at roots interpolated on a fine grid).
    t_fine = np.linspace(0, d.period_s, 200_000, endpoint=False)
    u_fine = d.signals(t_fine)
    for j, inp in enumerate(d.to_dict()["inputs"]):
        w = 2 * np.pi * np.array(inp["frequencies_hz"])
        a, phi = np.array(inp["component_amplitudes"]), np.array(inp["phases_rad"])

        def slope(t, w=w, a=a, phi=phi):
            return (a * w * np.cos(np.multiply.outer(t, w) + phi)).sum(-1)

        v = u_fine[:, j]
        i = np.flatnonzero(v[:-1] * v[1:] < 0)
        roots = t_fine[i] - v[i] * (t_fine[i + 1] - t_fine[i]) / (v[i + 1] - v[i])
        assert slope(0.0) > 0.0, j
        assert slope(0.0) <= np.abs(slope(roots)).min() * (1 + 1e-6), j


@pytest.mark.parametrize("amplitude", [AMPLITUDE_US, [40.0, 40.0, 60.0, 60.0]])
def test_peak_equals_amplitude(amplitude):
    d = design_multisine(4, amplitude=amplitude)
    amps = np.broadcast_to(np.asarray(amplitude, dtype=float), (4,))
    t_fine = np.linspace(0.0, d.period_s, 400_000, endpoint=False)
    peak = np.abs(d.signals(t_fine)).max(axis=0)
    assert np.allclose(peak, amps, rtol=1e-6), peak
    assert np.all(peak <= amps * (1 + 1e-9)), peak
    _, u = d.sampled()
    sampled_peak = np.abs(u).max(axis=0)
    assert np.all((sampled_peak <= amps * (1 + 1e-9)) & (sampled_peak > 0.999 * amps))
    for j in range(4):
        c = d.component_amplitudes[j]
        assert np.all(c == c[0]) and c[0] > 0, "flat spectrum: equal amplitudes"
    assert np.array_equal(d.amplitudes, amps)


def test_zero_amplitude_input_is_silent():
    d = design_multisine(2, amplitude=[40.0, 0.0])
    _, u = d.sampled()
    assert np.all(u[:, 1] == 0.0) and np.abs(u[:, 0]).max() > 39.9
    assert np.all(np.isfinite(d.rpf))


# -- determinism, caching, evaluation at any time --------------------------------------
def test_deterministic(paper_design):
    settings = (4, 10.0, 0.1, 1.5, 0.01, (AMPLITUDE_US,) * 4)
    ms._optimized_shape.cache_clear()
    first = ms._build_design(*settings)
    ms._optimized_shape.cache_clear()
    second = ms._build_design(*settings)
    assert first is not second
    for a, b in [(first, second), (first, paper_design)]:
        assert a.to_dict() == b.to_dict()
        assert np.array_equal(a.sampled()[1], b.sampled()[1])
    assert design_multisine(4, amplitude=AMPLITUDE_US) is design_multisine(
        4, 10, 0.1, 1.5, 0.01, [AMPLITUDE_US] * 4
    )


def test_design_does_not_hinge_on_round_off_with_one_blas_thread():
    """The same with OpenBLAS on one thread (as Dask's workers and many containers run
    it): another summation order, and an input's mirror -u(-t) was what round-off found
    there until a fixed rule chose between the two."""
    test = f"{Path(__file__).resolve()}::test_design_does_not_hinge_on_round_off"
    done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                           test], capture_output=True, text=True, timeout=300,
                          env={**os.environ, "OPENBLAS_NUM_THREADS": "1"},
                          cwd=Path(__file__).resolve().parent.parent)
    assert done.returncode == 0, done.stdout[-2000:]


def test_design_does_not_hinge_on_round_off(paper_design, monkeypatch):
    """Another numpy build (other SIMD paths) must give the vehicle the same signals.

    Relative noise of 1e-13 on every evaluation of the shape stands in for it.
    """
    rng = np.random.default_rng(3)
    on_grid, at = ms._shape_on_grid, ms._shape_at
    monkeypatch.setattr(
        ms, "_shape_on_grid", lambda k, p, n: on_grid(k, p, n) * (1 + 1e-13 * rng.normal(size=n))
    )
    monkeypatch.setattr(ms, "_shape_at", lambda k, p, s: at(k, p, s) * (1 + 1e-13 * rng.normal()))
    ms._optimized_shape.cache_clear()
    try:
        noisy = ms._build_design(4, 10.0, 0.1, 1.5, 0.01, (AMPLITUDE_US,) * 4)
    finally:
        ms._optimized_shape.cache_clear()
    difference = np.abs(noisy.sampled()[1] - paper_design.sampled()[1]).max()
    assert difference < 1e-4, f"signals differ by {difference:.2e} us"


def test_design_is_read_only(paper_design):
    with pytest.raises(ValueError, match="read-only"):
        paper_design.phases_rad[0][0] = 0.0
    with pytest.raises(ValueError, match="read-only"):
        paper_design.amplitudes[0] = 1.0


def test_signals_at_any_time(paper_design):
    d = paper_design
    t, u = d.sampled()
    assert t.shape == (1000,) and u.shape == (1000, 4)
    assert np.allclose(t, np.arange(1000) * 0.01, rtol=0, atol=1e-12)
    # The grid, evaluated again; independent formula from the JSON form.
    assert np.allclose(d.signals(t), u, rtol=0, atol=1e-12)
    assert np.allclose(_direct_signals(d, t), u, rtol=0, atol=1e-9)
    # Arbitrary (jittery) times equal the independent formula.
    rng = np.random.default_rng(7)
    t_jitter = np.sort(rng.uniform(0.0, 3 * d.period_s, 500))
    assert np.allclose(d.signals(t_jitter), _direct_signals(d, t_jitter), rtol=0, atol=1e-9)
    # T-periodic, also far into a flight and before t = 0.
    for shift in (d.period_s, 7 * d.period_s, -3 * d.period_s, 360 * d.period_s):
        assert np.allclose(d.signals(t + shift), u, rtol=0, atol=1e-8), shift
    # Between grid points, the sampled signal is the continuous one.
    idx = 123
    assert np.allclose(d.signals(t[idx]), u[idx], atol=1e-12)
    assert d.signals(0.5).shape == (1, 4) and d.at(0.5).shape == (4,)
    assert np.allclose(d.at(t[idx]), u[idx], atol=1e-12)


def test_one_instant_is_the_vectorized_signals(paper_design):
    """``at`` (compiled: the per-sample paths evaluate one instant at a time) is
    ``signals`` to 1e-12 of the amplitude, across periods, before t = 0 and an hour into
    a flight, times a scale per input, and so is a pickled copy's (its arrays arrive
    writable, as a design from the worker process does)."""
    d = paper_design
    rng = np.random.default_rng(11)
    t = np.concatenate([rng.uniform(-3 * d.period_s, 3 * d.period_s, 300),
                        3600.0 + rng.uniform(0.0, d.period_s, 100), [0.0, d.period_s]])
    expected = d.signals(t)
    scale = np.array([1.0, 0.25, 0.0, 2.0])
    for each in (d, pickle.loads(pickle.dumps(d))):
        got = np.array([each.at(float(x)) for x in t])
        assert np.abs(got - expected).max() <= 1e-12 * AMPLITUDE_US
        scaled = np.array([each.at(x, scale) for x in t])
        assert np.abs(scaled - expected * scale).max() <= 1e-12 * AMPLITUDE_US
    assert np.abs(expected).max() > 0.9 * AMPLITUDE_US  # every input: its peak
    with pytest.raises(ValueError, match="shape"):
        d.at(0.1, np.ones(3))


def test_to_dict_is_json_ready(paper_design):
    doc = json.loads(json.dumps(paper_design.to_dict()))
    assert doc["settings"] == {
        "n_inputs": 4,
        "period_s": 10.0,
        "f_min_hz": 0.1,
        "f_max_hz": 1.5,
        "sample_period_s": 0.01,
        "amplitudes": [AMPLITUDE_US] * 4,
    }
    assert doc["rpf"] == paper_design.rpf.tolist()
    assert [i["frequencies_hz"] for i in doc["inputs"]][3] == [0.4, 0.8, 1.2]


# -- bad settings ------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"n_inputs": 0}, "n_inputs"),
        ({"n_inputs": 2.5}, "n_inputs"),
        ({"n_inputs": 16}, "fewer than the 16 inputs"),
        ({"n_inputs": 4, "period_s": 0.0}, "period_s"),
        ({"n_inputs": 4, "period_s": -10.0}, "period_s"),
        ({"n_inputs": 4, "period_s": float("nan")}, "period_s"),
        ({"n_inputs": 4, "f_min_hz": 0.0}, "f_min_hz"),
        ({"n_inputs": 4, "f_min_hz": 1.5, "f_max_hz": 0.1}, "above f_min_hz"),
        ({"n_inputs": 4, "sample_period_s": 0.5}, "Nyquist"),
        ({"n_inputs": 4, "sample_period_s": 0.0}, "sample_period_s"),
        ({"n_inputs": 4, "period_s": 10.005}, "whole number of samples"),
        ({"n_inputs": 2, "period_s": 2.0, "f_min_hz": 0.6, "f_max_hz": 0.9}, "harmonic"),
        ({"n_inputs": 4, "amplitude": [40.0, 60.0]}, "one per input"),
        ({"n_inputs": 4, "amplitude": -40.0}, "non-negative"),
        ({"n_inputs": 4, "amplitude": float("inf")}, "finite"),
    ],
)
def test_bad_settings_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        design_multisine(**kwargs)


# -- CLI ---------------------------------------------------------------------------------
def test_cli_json(capsys, paper_design):
    assert cli.main(["excitation", "design", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["settings"]["amplitudes"] == [40.0] * 4
    assert doc["settings"]["period_s"] == 10.0
    assert len(doc["inputs"]) == 4
    assert doc["inputs"][0]["frequencies_hz"] == pytest.approx([0.1, 0.5, 0.9, 1.3])
    assert doc["inputs"][3]["harmonics"] == [4, 8, 12]
    assert doc["rpf"] == pytest.approx(paper_design.rpf.tolist())
    assert all(len(i["phases_rad"]) == len(i["frequencies_hz"]) for i in doc["inputs"])


def test_cli_csv_and_table(capsys, tmp_path):
    path = tmp_path / "exc.csv"
    argv = ["excitation", "design", "--inputs", "3", "--period", "20", "--fmin", "0.2"]
    argv += ["--fmax", "1.0", "--dt", "0.02", "--amplitude", "40", "40", "60", "--csv", str(path)]
    assert cli.main(argv) == 0
    out = capsys.readouterr().out
    assert "RPF" in out and "0.2 0.35 0.5 0.65 0.8 0.95" in out
    with open(path) as f:
        assert f.readline().strip() == "t,u1,u2,u3"
    data = np.loadtxt(path, delimiter=",", skiprows=1)
    assert data.shape == (1000, 4)
    d = design_multisine(3, 20.0, 0.2, 1.0, 0.02, [40, 40, 60])
    t, u = d.sampled()
    assert np.allclose(data[:, 0], t, atol=1e-9)
    assert np.allclose(data[:, 1:], u, rtol=1e-8, atol=1e-9)
    assert np.abs(data[:, 3]).max() == pytest.approx(60.0, rel=1e-3)


def test_cli_bad_settings(capsys):
    assert cli.main(["excitation", "design", "--fmax", "80"]) == 2
    assert "Nyquist" in capsys.readouterr().err
