"""The station's multisine designer: a new design comes from its worker process equal to
one built here, each is built once, settings that round to the same harmonics share it,
bad settings are refused with the reason, and closing stops the worker at once."""

from __future__ import annotations

import numpy as np
import pytest

from gcs.contract.excitation import excitation_design
from gcs.contract.parameters import EXC_FMIN, EXC_PERIOD
from gcs.server.designer import MultisineDesigner


def _same(a, b) -> None:
    assert a.period_s == b.period_s
    for mine, theirs in zip(a.harmonics + a.phases_rad + a.component_amplitudes,
                            b.harmonics + b.phases_rad + b.component_amplitudes, strict=True):
        # the same design; the optimiser's last bits may differ between processes (its
        # linear algebra's threads): 1e-12, not bit for bit
        np.testing.assert_allclose(mine, theirs, rtol=1e-12, atol=1e-12)


def test_a_new_design_from_the_worker_equals_one_built_here_and_is_built_once():
    designer = MultisineDesigner()
    try:
        params = {EXC_PERIOD: 12.0}
        design = designer.design(params)
        assert designer._worker.alive
        _same(design, excitation_design(params))
        assert not design.phases_rad[0].flags.writeable  # shared: read-only as the cache's
        assert designer.design({EXC_PERIOD: 12.0}) is design
        # 0.1 Hz as a float32 parameter holds the same harmonics: the same multisine
        assert designer.design({EXC_PERIOD: 12.0, EXC_FMIN: float(np.float32(0.1))}) is design
        assert designer.builds == 1
    finally:
        designer.close()
    assert not designer._worker.alive


def test_settings_that_make_no_design_are_refused_with_the_reason():
    designer = MultisineDesigner()
    try:
        with pytest.raises(ValueError):
            designer.design({EXC_PERIOD: 0.5})
    finally:
        designer.close()


def test_a_design_asked_to_stop_is_abandoned_and_the_worker_stopped():
    designer = MultisineDesigner()
    calls = []

    def stop_soon() -> bool:
        calls.append(1)
        return len(calls) > 2  # after about 0.4 s of waiting

    try:
        assert designer.design({EXC_PERIOD: 300.0}, stop_soon) is None
        assert not designer._worker.alive and designer.builds == 0
    finally:
        designer.close()
    assert designer.design({EXC_PERIOD: 12.0}) is None  # closed: nothing more is built
