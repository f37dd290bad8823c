"""Orthogonal phase-optimized multisine inputs (Morelli 2003; SIDPAC ``mkmsswp``).

Each of ``m`` inputs is a sum of equal-amplitude sines at harmonics of the base
frequency ``f0 = 1/T``:

    u_j(t) = sum_{k in K_j} a_j * sin(2*pi*k*t/T + phi_k)          j = 0 .. m-1

    T       period (s); every input is T-periodic and evaluable at any t
    k       harmonic index, frequency f_k = k/T (Hz), w_k = 2*pi*f_k (rad/s)
    K_j     harmonics of input j: the indices k = ceil(f_min*T) .. floor(f_max*T)
            (a small tolerance absorbs floating point, e.g. 1.5 Hz * 10 s), dealt
            out interleaved, K_j = {k_j, k_{j+m}, k_{j+2m}, ...}
    a_j     component amplitude (command units, e.g. PWM microseconds); equal
            within an input (flat power spectrum), chosen so that
            max_t |u_j(t)| = A_j, the input's amplitude
    phi_k   phase (rad)

Because no harmonic is shared, the inputs are mutually orthogonal over one period
(in continuous time, and on any uniform grid of N samples per period with every
k < N/2), so a frequency-domain estimator can separate the inputs' effects even
when all are applied at once.

Phases. The start is Schroeder's low-peak-factor formula
for a flat spectrum of M components (Schroeder 1970),

    phi_i = phi_1 - pi * i * (i - 1) / M          i = 1 .. M

then the phases of each input are optimized to minimize the relative peak factor

    RPF(u) = (max(u) - min(u)) / (2 * sqrt(2) * rms(u))

which is 1 for a single sine. The rms of an input is fixed by its amplitudes
(Parseval: rms^2 = M * a^2 / 2), so minimizing RPF is minimizing the peak-to-peak
range. That is a non-smooth minimax problem; it is solved as

1. ``scipy.optimize.minimize`` (BFGS) on a smooth surrogate of the range on a
   uniform grid of one period, the log-sum-exp soft maximum of u and of -u,
   ``LSE_b(u) + LSE_b(-u)`` with ``LSE_b(x) = log(sum(exp(b*x))) / b``, with the
   sharpness b raised in steps (continuation) and its exact gradient
   (``d u_n / d phi_k = cos(w_k t_n + phi_k)``, both via the FFT);
2. from the Schroeder phases and a few random starts, drawn from a generator
   seeded by the harmonic set itself (never the global random state), keeping
   the start whose *true* RPF (on a finer grid, peaks refined) is lowest;
3. a minimax polish of the best phases (epigraph form, SLSQP) for small inputs.

Last, each input's time origin is moved to a zero crossing, the one with the
smallest slope (rising, on a tie): ``phi_k += w_k * tau`` with one tau for all
components of that input, so ``u_j(0) = 0`` and, T-periodic, ``u_j(T) = 0``: the
input can be switched on and off without a step (the last sample, at T - dt, is
one ordinary sample step away from zero). The time shift leaves the RPF unchanged.

The design is a pure function of its settings (the vehicle's ``EXC_*``
parameters): the vehicle and the station build the same signals independently,
and the station can use ``frequencies_hz()`` as its estimator bins. Designs are
cached by their settings; the optimized shape is cached by its harmonic set.
Choices between equivalent candidates (equal RPFs from different starts, equal
slopes at the crossings of a symmetric signal, an input and its negated time-reversal
-u(-t), whose phases are -phi) follow fixed rules, not round-off,
so round-off differences (another numpy/scipy build) move the signals by far less
than a microsecond instead of onto another, equivalent design (tested with 1e-13
noise on every evaluation: 1e-7 us).

A limit worth knowing. An input's harmonics are r, r+m, r+2m, ... so its analytic
signal is a carrier times an envelope, z(t) = e^{i r th} P(e^{i m th}) with
th = 2 pi t / T and P a polynomial with equal-modulus coefficients. The envelope |P| repeats
every T/m while the carrier turns by 2 pi r / m in that time, so u = Re(z) meets
the envelope's peak in m / gcd(r, m) directions. With r = 0 or r = m/2 the phases
can hide that peak off the real axis; with q = m / gcd(r, m) > 2 they cannot (for
q = 4, some direction is within 45 degrees of it). So in the 4-input, 10 s,
0.1-1.5 Hz design the sets {1, 5, 9, 13} and {3, 7, 11, 15} reach only RPF 1.156
and 1.190, against 1.023 for {2, 6, 10, 14} and 1.002 for {4, 8, 12}; an
exhaustive phase search in the tests finds the same minima. More components per
input (a longer T) lower it: about 1.09 at worst for T = 30 s.

References:
    E. A. Morelli, "Multiple input design for real-time parameter estimation in
    the frequency domain", 13th IFAC Symposium on System Identification
    (SYSID 2003), Rotterdam, 2003.
    M. R. Schroeder, "Synthesis of low-peak-factor signals and binary sequences
    with low autocorrelation", IEEE Trans. Inf. Theory 16(1), 85-89, 1970.
    E. A. Morelli, V. Klein, "Aircraft System Identification: Theory and
    Practice", 2nd ed., 2016, ch. 9 (SIDPAC ``mkmsswp.m``, ``peakfactor.m``).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "MultisineDesign",
    "design_multisine",
    "harmonic_indices",
    "relative_peak_factor",
    "schroeder_phases",
]

_HARMONIC_TOL = 1e-4
"""Tolerance on f*T when picking harmonics (f_max = 1.5 Hz, T = 10 s gives k = 15).

Wide enough for settings that crossed the MAVLink wire as float32 (0.1 Hz becomes
0.100000001 Hz, relative error up to 6e-8 on f*T up to ~600): the station, designing
from the float32 parameters it heard, picks the harmonics the vehicle picked from
its own."""

_WHOLE_SAMPLES_TOL = 1e-6
"""Relative tolerance on T / dt being a whole number of samples."""

_BETAS = (30.0, 100.0)
"""Continuation of the soft-max sharpness (signal in units of one component).

Starting softer (b = 10) over-smooths: on {3, 7, 11, 15} every start then lands in a
basin at RPF 1.192 instead of 1.190."""

_TIE = 1e-6
"""Relative tolerance under which two candidates (RPFs, crossing slopes) are a tie,
broken by a fixed rule rather than by round-off."""

_POLISH_MAX_COMPONENTS = 32
"""Above this many components per input, skip the (dense) SLSQP minimax polish."""


# -- small pure helpers ---------------------------------------------------------------
def relative_peak_factor(u: np.ndarray) -> float:
    """RPF = (max(u) - min(u)) / (2 * sqrt(2) * rms(u)); 1 for a sampled sine.

    ``u`` is one signal, 1-D, sampled over a whole number of periods.
    """
    u = np.asarray(u, dtype=float)
    if u.ndim != 1 or u.size < 2:
        raise ValueError(f"relative_peak_factor needs a 1-D signal, got shape {u.shape}")
    if not np.all(np.isfinite(u)):
        raise ValueError("relative_peak_factor needs a finite signal")
    rms = math.sqrt(float(np.mean(u * u)))
    if rms == 0.0:
        raise ValueError("relative_peak_factor of an all-zero signal is undefined")
    return float(u.max() - u.min()) / (2.0 * math.sqrt(2.0) * rms)


def harmonic_indices(period_s: float, f_min_hz: float, f_max_hz: float) -> np.ndarray:
    """Harmonic indices k of ``1/period_s`` with ``f_min_hz <= k/T <= f_max_hz``."""
    k_lo = max(1, math.ceil(f_min_hz * period_s - _HARMONIC_TOL))
    k_hi = math.floor(f_max_hz * period_s + _HARMONIC_TOL)
    return np.arange(k_lo, k_hi + 1, dtype=int)


def schroeder_phases(n_components: int) -> np.ndarray:
    """Schroeder (1970) phases for a flat spectrum: phi_i = -pi*i*(i-1)/M, i = 1..M."""
    i = np.arange(1, n_components + 1, dtype=float)
    return -np.pi * i * (i - 1.0) / n_components


def _wrap(phi: np.ndarray) -> np.ndarray:
    """Phases into [-pi, pi)."""
    return (np.asarray(phi, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi


def _grid_size(k_max: int, per_cycle: int, minimum: int) -> int:
    """A power-of-two grid over one period with ``per_cycle`` points per fastest cycle."""
    return max(minimum, 1 << math.ceil(math.log2(per_cycle * k_max)))


# -- the unit shape: u(s) = sum_k sin(2*pi*k*s + phi_k), s = t/T in [0, 1) -----------
def _shape_on_grid(k: np.ndarray, phi: np.ndarray, n: int) -> np.ndarray:
    """u at s = i/n, i = 0..n-1, by one inverse real FFT (needs every k < n/2).

    u_i = Re(sum_k -j e^{j phi_k} e^{j 2 pi k i / n}); irfft's 1/n and the factor 2
    of the Hermitian half are undone by the weight n/2.
    """
    spectrum = np.zeros(n // 2 + 1, dtype=complex)
    spectrum[k] = -1j * np.exp(1j * phi) * (n / 2.0)
    return np.fft.irfft(spectrum, n)


def _shape_at(k: np.ndarray, phi: np.ndarray, s: float | np.ndarray) -> np.ndarray:
    return np.sin(2.0 * np.pi * np.multiply.outer(s, k) + phi).sum(axis=-1)


def _shape_slope_at(k: np.ndarray, phi: np.ndarray, s: float | np.ndarray) -> np.ndarray:
    """du/ds."""
    return (2.0 * np.pi * k * np.cos(2.0 * np.pi * np.multiply.outer(s, k) + phi)).sum(axis=-1)


def _extrema(k: np.ndarray, phi: np.ndarray) -> tuple[float, float]:
    """(max u, min u) over one period: fine grid, parabolic peaks, best ones refined.

    Every local maximum of a grid with 64 points per fastest cycle is located by a
    parabola through its three points (error a few 1e-6 of the peak); those within
    1e-3 of the best are then refined by a bounded scalar search on u itself.
    """
    from scipy.optimize import minimize_scalar  # scipy.optimize: imported when designing

    n = _grid_size(int(k.max()), 64, 4096)
    h = 1.0 / n
    u = _shape_on_grid(k, phi, n)
    result = []
    for sign in (1.0, -1.0):
        v = sign * u
        left, right = np.roll(v, 1), np.roll(v, -1)
        local = np.flatnonzero((v >= left) & (v > right))
        curvature = left[local] - 2.0 * v[local] + right[local]  # <= 0 at a maximum
        with np.errstate(divide="ignore", invalid="ignore"):
            offset = np.where(curvature < 0.0, 0.5 * (left[local] - right[local]) / curvature, 0.0)
        estimate = v[local] - 0.25 * (left[local] - right[local]) * offset
        best = float(v.max())
        tol = 1e-3 * max(float(np.abs(u).max()), 1e-300)
        for i in local[estimate >= estimate.max() - tol]:
            r = minimize_scalar(
                lambda s, sign=sign: -sign * float(_shape_at(k, phi, s)),
                bounds=((i - 1) * h, (i + 1) * h),
                method="bounded",
                options={"xatol": 1e-12},
            )
            best = max(best, -float(r.fun))
        result.append(sign * best)
    return result[0], result[1]


def _shape_rpf(k: np.ndarray, phi: np.ndarray) -> float:
    hi, lo = _extrema(k, phi)
    rms = math.sqrt(k.size / 2.0)  # Parseval, unit components
    return (hi - lo) / (2.0 * math.sqrt(2.0) * rms)


def _soft_range_descent(k: np.ndarray, phi0: np.ndarray, n: int) -> np.ndarray:
    """Minimize LSE_b(u) + LSE_b(-u) over the phases, b raised in steps.

    d/dphi_k [LSE_b(u) + LSE_b(-u)] = sum_n (w+_n - w-_n) cos(2 pi k n/N + phi_k),
    w+- = softmax(+-b u): evaluated as Re(e^{j phi_k} conj(G_k)), G = FFT(w+ - w-).
    """
    from scipy.optimize import minimize

    phi = np.array(phi0, dtype=float)
    for beta in _BETAS:

        def cost(p: np.ndarray, beta: float = beta) -> tuple[float, np.ndarray]:
            u = _shape_on_grid(k, p, n)
            hi, lo = float(u.max()), float(u.min())
            # LSE_b(u) = hi + log(sum(exp(b (u - hi)))) / b, stable; likewise for -u.
            e_hi = np.exp(beta * (u - hi))
            e_lo = np.exp(beta * (lo - u))
            sum_hi, sum_lo = float(e_hi.sum()), float(e_lo.sum())
            value = (hi - lo) + (math.log(sum_hi) + math.log(sum_lo)) / beta
            g = np.fft.rfft(e_hi / sum_hi - e_lo / sum_lo)[k]
            grad = np.real(np.exp(1j * p) * np.conj(g))
            return value, grad

        # BFGS, not L-BFGS-B: scipy's L-BFGS-B makes tiny BLAS calls that, with a
        # threaded OpenBLAS on a busy 2-core machine, ran 5-10x slower (measured).
        phi = minimize(cost, phi, jac=True, method="BFGS", options={"maxiter": 200}).x
    return phi


def _minimax_polish(k: np.ndarray, phi0: np.ndarray) -> np.ndarray:
    """Epigraph form on a grid: min hi + lo  s.t.  u_n <= hi, -u_n <= lo (SLSQP)."""
    from scipy.optimize import minimize

    n = _grid_size(int(k.max()), 32, 1024)
    s = np.arange(n) / n
    arg0 = 2.0 * np.pi * np.outer(s, k)
    m = k.size
    ones, zeros = np.ones((n, 1)), np.zeros((n, 1))

    def constraints(z: np.ndarray) -> np.ndarray:
        u = np.sin(arg0 + z[:m]).sum(axis=1)
        return np.concatenate([z[m] - u, z[m + 1] + u])

    def constraints_jac(z: np.ndarray) -> np.ndarray:
        c = np.cos(arg0 + z[:m])
        return np.block([[-c, ones, zeros], [c, zeros, ones]])

    u0 = np.sin(arg0 + phi0).sum(axis=1)
    z0 = np.concatenate([phi0, [u0.max(), -u0.min()]])
    grad = np.concatenate([np.zeros(m), [1.0, 1.0]])
    r = minimize(
        lambda z: z[m] + z[m + 1],
        z0,
        jac=lambda z: grad,
        constraints=[{"type": "ineq", "fun": constraints, "jac": constraints_jac}],
        method="SLSQP",
        options={"maxiter": 200, "ftol": 1e-12},
    )
    return r.x[:m]


def _n_starts(n_components: int) -> int:
    """Schroeder plus random restarts; fewer for large inputs (they are easy)."""
    if n_components <= 16:
        return 8
    if n_components <= 64:
        return 4
    return 2


_MIRROR_TIE = 1e-6
"""rad: a phase this close to its mirror's (0 or pi) does not decide ``_mirror_rule``."""


def _mirror_rule(phi: np.ndarray) -> np.ndarray:
    """phi or -phi, by a fixed rule: -phi is the input negated and run backwards,
    -u(-t), with the same range, the same crossings and slopes (u(0) = 0 on the same
    gentlest rising one), so the descent lands on either by round-off (seen: harmonics
    {3, 7, 11, 15} with one OpenBLAS thread and 1e-13 noise, 80 us apart). The first
    phase that is not its own mirror decides, the second component's first, then the
    rest, then the first's: the positive one is kept (the order keeps the designs flown
    before the rule: their second phases were positive)."""
    mirrored = _wrap(-phi)
    order = [*range(1, phi.size), 0]
    for c in order:
        if abs(phi[c] - mirrored[c]) > _MIRROR_TIE:
            return phi if phi[c] > mirrored[c] else mirrored
    return phi


def _zero_crossing_shift(k: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Phases moved so that u(0) = 0 at the zero crossing of smallest |slope|.

    u_new(s) = u(s + s0), i.e. phi_k += 2*pi*k*s0 (phi_k += w_k*tau, tau = s0*T).
    Crossings are bracketed on a fine grid and refined (Brent). Symmetric signals
    have several crossings of equal |slope|; the tie (within _TIE) goes to a rising
    crossing, then to the earliest, so round-off never decides between them.
    """
    from scipy.optimize import brentq

    n = _grid_size(int(k.max()), 64, 4096)
    u = _shape_on_grid(k, phi, n)
    u_next = np.roll(u, -1)
    crossings = np.flatnonzero((u == 0.0) | (u * u_next < 0.0))
    if crossings.size == 0:  # impossible for a zero-mean signal; stay safe
        return _wrap(phi)
    roots = np.array(
        [
            i / n
            if u[i] == 0.0
            else brentq(lambda s: float(_shape_at(k, phi, s)), i / n, (i + 1) / n, xtol=1e-15)
            for i in crossings
        ]
    )
    slopes = _shape_slope_at(k, phi, roots)
    gentlest = np.abs(slopes) <= np.abs(slopes).min() * (1.0 + _TIE)
    rising = gentlest & (slopes > 0.0)
    s0 = roots[np.flatnonzero(rising if rising.any() else gentlest)[0]]
    return _wrap(phi + 2.0 * np.pi * k * s0)


@functools.lru_cache(maxsize=64)
def _optimized_shape(harmonics: tuple[int, ...]) -> tuple[np.ndarray, float, float]:
    """Phases, RPF and peak |u| of the unit-component input with these harmonics.

    The shape in normalized time s = t/T depends on the harmonic indices only, so it
    is cached by them. Restarts are drawn from a generator seeded by the indices.
    """
    k = np.asarray(harmonics, dtype=int)
    m = k.size
    if m == 1:
        phi = np.zeros(1)  # a sine: RPF 1, starts at zero
    else:
        n = _grid_size(int(k.max()), 32, 512)
        rng = np.random.default_rng(np.random.SeedSequence([m, *harmonics]))
        starts = [schroeder_phases(m)]
        starts += [rng.uniform(-np.pi, np.pi, m) for _ in range(_n_starts(m) - 1)]
        best_phi, best_rpf = starts[0], _shape_rpf(k, starts[0])
        for start in starts:
            phi = _soft_range_descent(k, start, n)
            rpf = _shape_rpf(k, phi)
            if rpf < best_rpf - _TIE:  # a tie keeps the earlier start
                best_phi, best_rpf = phi, rpf
        if m <= _POLISH_MAX_COMPONENTS:
            phi = _minimax_polish(k, best_phi)
            if _shape_rpf(k, phi) < best_rpf - _TIE:
                best_phi = phi
        phi = best_phi
    phi = _mirror_rule(_zero_crossing_shift(k, phi))
    hi, lo = _extrema(k, phi)
    rms = math.sqrt(m / 2.0)
    phi.setflags(write=False)
    return phi, (hi - lo) / (2.0 * math.sqrt(2.0) * rms), max(hi, -lo)


# -- the design ---------------------------------------------------------------------------
@functools.cache
def _multisine_at():
    """The compiled kernel of ``MultisineDesign.at``, imported (numba with it) on first use."""
    from gcs.estimator.kernels import multisine_at

    return multisine_at


def _frozen(a: np.ndarray, dtype: type) -> np.ndarray:
    a = np.array(a, dtype=dtype)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class MultisineDesign:
    """An orthogonal multisine: per input, harmonics, phases and amplitudes.

    period_s:             T (s), the period of every input.
    f_min_hz, f_max_hz:   requested band (Hz); the harmonics k/T lie inside it.
    sample_period_s:      dt (s) of ``sampled()``; T is a whole number of samples.
    amplitudes:           (n_inputs,) peak |u| per input, command units (e.g. us).
    harmonics:            per input, integer harmonic indices k (f = k/T), ascending.
    phases_rad:           per input, phase of each component (rad), in [-pi, pi).
    component_amplitudes: per input, amplitude of each component (equal within one).
    rpf:                  (n_inputs,) relative peak factor of each input.

    Arrays are read-only: designs are cached and shared.
    """

    period_s: float
    f_min_hz: float
    f_max_hz: float
    sample_period_s: float
    amplitudes: np.ndarray
    harmonics: tuple[np.ndarray, ...]
    phases_rad: tuple[np.ndarray, ...]
    component_amplitudes: tuple[np.ndarray, ...]
    rpf: np.ndarray

    def __post_init__(self) -> None:
        m = len(self.harmonics)
        amplitudes = _frozen(self.amplitudes, float).reshape(-1)
        rpf = _frozen(self.rpf, float).reshape(-1)
        harmonics = tuple(_frozen(h, int).reshape(-1) for h in self.harmonics)
        phases = tuple(_frozen(p, float).reshape(-1) for p in self.phases_rad)
        comps = tuple(_frozen(c, float).reshape(-1) for c in self.component_amplitudes)
        if m == 0 or amplitudes.shape != (m,) or rpf.shape != (m,):
            raise ValueError("need at least one input, and one amplitude and RPF per input")
        if len(phases) != m or len(comps) != m:
            raise ValueError("need phases and component amplitudes for every input")
        for j in range(m):
            if harmonics[j].size == 0 or not (
                phases[j].shape == comps[j].shape == harmonics[j].shape
            ):
                raise ValueError(f"input {j}: one phase and amplitude per harmonic, at least one")
        everything = np.concatenate(harmonics)
        if np.unique(everything).size != everything.size or everything.min() < 1:
            raise ValueError("harmonics must be positive and used by one input only")
        object.__setattr__(self, "amplitudes", amplitudes)
        object.__setattr__(self, "rpf", rpf)
        object.__setattr__(self, "harmonics", harmonics)
        object.__setattr__(self, "phases_rad", phases)
        object.__setattr__(self, "component_amplitudes", comps)
        # Flattened once for signals(): component -> input membership.
        owner = np.concatenate([np.full(h.size, j) for j, h in enumerate(harmonics)])
        membership = np.zeros((everything.size, m))
        membership[np.arange(everything.size), owner] = 1.0
        object.__setattr__(self, "_k", everything.astype(float))
        object.__setattr__(self, "_phi", np.concatenate(phases))
        object.__setattr__(self, "_mixer", np.concatenate(comps)[:, None] * membership)
        # The same, packed for at()'s kernel: rows k, phi, a and the input
        object.__setattr__(self, "_terms", _frozen(
            [self._k, self._phi, np.concatenate(comps), owner], float))
        object.__setattr__(self, "_unit", _frozen(np.ones(m), float))

    @property
    def n_inputs(self) -> int:
        return len(self.harmonics)

    @property
    def n_samples(self) -> int:
        """Samples per period at ``sample_period_s``."""
        return round(self.period_s / self.sample_period_s)

    def frequencies_hz(self, input_index: int | None = None) -> np.ndarray:
        """Sorted component frequencies (Hz) of one input, or of all inputs when None."""
        if input_index is None:
            k = np.sort(np.concatenate(self.harmonics))
        else:
            k = self.harmonics[input_index]
        return k / self.period_s

    def signals(self, t: float | np.ndarray) -> np.ndarray:
        """Inputs at times ``t`` (s, scalar or (N,)): (N, n_inputs), command units.

        Periodic: any t works (negative, jittery, hours into a flight); the phase is
        taken from ``t mod T`` so large t loses no precision.
        """
        t = np.atleast_1d(np.asarray(t, dtype=float))
        if t.ndim != 1:
            raise ValueError(f"t must be a scalar or 1-D, got shape {t.shape}")
        s = np.mod(t, self.period_s) / self.period_s
        return np.sin(2.0 * np.pi * np.outer(s, self._k) + self._phi) @ self._mixer

    def at(self, t: float, scale: np.ndarray | None = None) -> np.ndarray:
        """Inputs at one time ``t`` (s): (n_inputs,), each times ``scale`` (n_inputs,) when
        given. ``signals`` to rounding, compiled (``gcs.estimator.kernels``): about a
        microsecond where ``signals`` at one instant takes several (numpy's small calls),
        for the paths that evaluate it a sample at a time."""
        if scale is None:
            scale = self._unit
        else:
            scale = np.ascontiguousarray(scale, dtype=float)  # the layout compiled for
            if scale.shape != self._unit.shape:
                raise ValueError(f"scale must have shape {self._unit.shape}, got {scale.shape}")
        out = np.empty(self.n_inputs)
        _multisine_at()(float(t), float(self.period_s), self._terms, scale, out)
        return out

    def sampled(self) -> tuple[np.ndarray, np.ndarray]:
        """One period at ``sample_period_s``: t (N,) and signals (N, n_inputs)."""
        t = np.arange(self.n_samples) * self.sample_period_s
        return t, self.signals(t)

    def to_dict(self) -> dict:
        """JSON-ready: settings, and per input its frequencies, phases and RPF."""
        return {
            "method": "orthogonal phase-optimized multisine (Morelli 2003)",
            "settings": {
                "n_inputs": self.n_inputs,
                "period_s": self.period_s,
                "f_min_hz": self.f_min_hz,
                "f_max_hz": self.f_max_hz,
                "sample_period_s": self.sample_period_s,
                "amplitudes": self.amplitudes.tolist(),
            },
            "rpf": self.rpf.tolist(),
            "inputs": [
                {
                    "input": j + 1,
                    "amplitude": float(self.amplitudes[j]),
                    "rpf": float(self.rpf[j]),
                    "harmonics": self.harmonics[j].tolist(),
                    "frequencies_hz": self.frequencies_hz(j).tolist(),
                    "phases_rad": self.phases_rad[j].tolist(),
                    "component_amplitudes": self.component_amplitudes[j].tolist(),
                }
                for j in range(self.n_inputs)
            ],
        }


def check_design(n_inputs: int, period_s: float, f_min_hz: float, f_max_hz: float,
                 sample_period_s: float) -> None:
    """Raise the ValueError ``design_multisine`` would raise for these settings (without
    designing anything: a parameter store checks a value with it before taking it)."""
    _check_settings(n_inputs, period_s, f_min_hz, f_max_hz, sample_period_s, 1.0)


def _check_settings(
    n_inputs: int,
    period_s: float,
    f_min_hz: float,
    f_max_hz: float,
    sample_period_s: float,
    amplitude: float | Sequence[float],
) -> tuple[int, float, float, float, float, tuple[float, ...]]:
    """Normalized, hashable settings, or a ValueError that says what is wrong."""
    if isinstance(n_inputs, bool) or int(n_inputs) != n_inputs or n_inputs < 1:
        raise ValueError(f"n_inputs must be a positive integer, got {n_inputs!r}")
    n_inputs = int(n_inputs)
    values = {
        "period_s": period_s,
        "f_min_hz": f_min_hz,
        "f_max_hz": f_max_hz,
        "sample_period_s": sample_period_s,
    }
    for name, v in values.items():
        if not math.isfinite(float(v)) or float(v) <= 0.0:
            raise ValueError(f"{name} must be positive and finite, got {v!r}")
    period_s, f_min_hz, f_max_hz, dt = (float(v) for v in values.values())
    if f_max_hz <= f_min_hz:
        raise ValueError(f"f_max_hz ({f_max_hz}) must be above f_min_hz ({f_min_hz})")
    nyquist = 0.5 / dt
    if f_max_hz >= nyquist:
        raise ValueError(
            f"f_max_hz ({f_max_hz} Hz) must be below the Nyquist frequency {nyquist:g} Hz "
            f"of sample_period_s = {dt} s"
        )
    samples = period_s / dt
    if abs(samples - round(samples)) > _WHOLE_SAMPLES_TOL * samples:
        raise ValueError(
            f"period_s ({period_s} s) must be a whole number of samples of "
            f"{dt} s (got {samples:g}), or the inputs are not orthogonal when sampled"
        )
    n_harmonics = harmonic_indices(period_s, f_min_hz, f_max_hz).size
    if n_harmonics < n_inputs:
        raise ValueError(
            f"{f_min_hz}-{f_max_hz} Hz holds {n_harmonics} harmonic(s) of 1/T = "
            f"{1.0 / period_s:g} Hz, fewer than the {n_inputs} inputs: widen the band "
            "or lengthen the period"
        )
    amps = np.atleast_1d(np.asarray(amplitude, dtype=float))
    if amps.ndim != 1 or amps.size not in (1, n_inputs):
        raise ValueError(
            f"amplitude must be one value or one per input ({n_inputs}), got {amplitude!r}"
        )
    if not np.all(np.isfinite(amps)) or np.any(amps < 0.0):
        raise ValueError(f"amplitudes must be finite and non-negative, got {amplitude!r}")
    amps = np.broadcast_to(amps, (n_inputs,))
    return n_inputs, period_s, f_min_hz, f_max_hz, dt, tuple(float(a) for a in amps)


def design_multisine(
    n_inputs: int,
    period_s: float = 10.0,
    f_min_hz: float = 0.1,
    f_max_hz: float = 1.5,
    sample_period_s: float = 0.01,
    amplitude: float | Sequence[float] = 1.0,
) -> MultisineDesign:
    """The orthogonal phase-optimized multisine for these settings (cached).

    ``amplitude`` is the peak |u| of every input, or one value per input, in command
    units (the paper: 40 us roll/pitch, 60 us yaw). Raises ValueError on settings
    that cannot make a design (see the messages).
    """
    return _design_cached(
        *_check_settings(n_inputs, period_s, f_min_hz, f_max_hz, sample_period_s, amplitude)
    )


@functools.lru_cache(maxsize=32)
def _design_cached(
    n_inputs: int,
    period_s: float,
    f_min_hz: float,
    f_max_hz: float,
    sample_period_s: float,
    amplitudes: tuple[float, ...],
) -> MultisineDesign:
    return _build_design(n_inputs, period_s, f_min_hz, f_max_hz, sample_period_s, amplitudes)


def _build_design(
    n_inputs: int,
    period_s: float,
    f_min_hz: float,
    f_max_hz: float,
    sample_period_s: float,
    amplitudes: tuple[float, ...],
) -> MultisineDesign:
    """Uncached build from checked settings (see ``_check_settings``)."""
    k_all = harmonic_indices(period_s, f_min_hz, f_max_hz)
    harmonics, phases, comps, rpf = [], [], [], []
    for j in range(n_inputs):
        k = k_all[j::n_inputs]  # interleaved: input j takes k_j, k_{j+m}, ...
        phi, shape_rpf, shape_peak = _optimized_shape(tuple(int(x) for x in k))
        harmonics.append(k)
        phases.append(phi)
        # a = A / peak of the unit-component shape, so that max |u_j| = A_j.
        comps.append(np.full(k.size, amplitudes[j] / shape_peak))
        rpf.append(shape_rpf)
    return MultisineDesign(
        period_s=period_s,
        f_min_hz=f_min_hz,
        f_max_hz=f_max_hz,
        sample_period_s=sample_period_s,
        amplitudes=np.array(amplitudes),
        harmonics=tuple(harmonics),
        phases_rad=tuple(phases),
        component_amplitudes=tuple(comps),
        rpf=np.array(rpf),
    )
