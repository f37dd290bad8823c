"""The axis verdict (gcs.estimator.verdict): one rule, known cases."""

import math

import numpy as np

from gcs.estimator.model import AxisEstimate, plus_model
from gcs.estimator.verdict import POOR_RELATIVE_BOUND, axis_verdict, poorly_determined

MODEL = plus_model()


def _roll(status="ok", sigmas=(0.02, 0.001, 0.001), condition=12.0):
    return AxisEstimate("roll", 5.0, ("Ar", "Br", "Cr"), [-0.36, -0.095, 0.087],
                        sigmas, status, condition, 0.1)


def test_ok_with_tight_bounds_is_usable_without_reasons():
    verdict = axis_verdict(_roll(), MODEL)
    assert verdict.usable and verdict.word == "ok" and verdict.reasons == ()
    assert verdict.describe() == "roll: ok"


def test_wide_bounds_are_named_term_by_term():
    # Br: 2 sigma = 0.03 = 32 % of 0.095; Cr: 2 %; Ar's 2 sigma 0.06 is 17 % of 0.36
    verdict = axis_verdict(_roll(sigmas=(0.03, 0.015, 0.001)), MODEL)
    assert verdict.usable
    assert set(verdict.poorly_determined) == {"Br"}
    assert verdict.poorly_determined["Br"] == 2 * 0.015 / 0.095 > POOR_RELATIVE_BOUND
    assert "Br ±32 %" in verdict.reasons[0]


def test_a_damping_whose_bound_spans_zero_is_poorly_determined():
    """The damping is judged as the motors are: a 2 sigma of 2.0 on -0.36 (556 %)
    leaves even its sign unknown."""
    verdict = axis_verdict(_roll(sigmas=(1.0, 0.001, 0.001)), MODEL)
    assert verdict.usable and set(verdict.poorly_determined) == {"Ar"}
    assert verdict.poorly_determined["Ar"] == 2.0 / 0.36


def test_an_infinite_sigma_is_poorly_determined():
    assert poorly_determined(_roll(sigmas=(0.02, math.inf, 0.001)), MODEL) == {"Br": math.inf}
    assert poorly_determined(_roll(sigmas=(math.inf, 0.001, 0.001)), MODEL) == {"Ar": math.inf}


def test_warming_up_and_unexcited_are_not_usable_and_say_why():
    warm = axis_verdict(_roll(status="warming_up", sigmas=(np.inf,) * 3), MODEL)
    assert not warm.usable and warm.word == "warming up"
    assert warm.reasons == ("too little data for a fit",)
    flat = axis_verdict(_roll(status="unexcited", condition=math.inf), MODEL, 1e3)
    assert not flat.usable and flat.word == "unexcited/collinear"
    assert "condition number infinite over the limit 1000" in flat.reasons[0]
    assert poorly_determined(_roll(status="unexcited"), MODEL) == {}
