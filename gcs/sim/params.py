"""The vehicle's parameter store, with the names of the MAVLink contract.

Every parameter has a default, a range and a description; a set outside the range
is refused (and answered with the unchanged value, as the PARAM protocol does).

Model parameters (``NDI_AR``, ``NDI_BR`` ...; one per identified parameter of the
frame's regression model, ``"NDI_" + name.upper()``) are *staged*: writing them
changes what is read back but not what the NDI flies. Writing ``NDI_COMMIT = 1``
checks the staged model (``gcs.controller.mixer.check_model``) and applies all of it
at once, or none of it: the NDI never runs half an old model and half a new one.
``NDI_COMMIT`` then reads back the number of commits applied so far (a station can
verify that its commit landed), or -1 if the last commit was refused.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

from gcs.estimator.model import ModelParams, RegressionModel


@dataclass(frozen=True)
class ParamSpec:
    name: str
    default: float
    minimum: float
    maximum: float
    description: str
    integer: bool = False


def model_param_name(parameter: str) -> str:
    """``"Br"`` -> ``"NDI_BR"``, ``"By1"`` -> ``"NDI_BY1"``."""
    return "NDI_" + parameter.upper()


COMMIT = "NDI_COMMIT"

_FIXED_SPECS = (
    # Roll/pitch s^2 + 14.4 s + 64: wn = 8 rad/s, zeta = 0.9. With the vehicle's
    # 30 ms motors, 20 Hz gyro filter and two-tick sensing-to-output pipeline the rate
    # loop's gain margin is ~1.9 (it rings below 0.52 B, measured); a model whose B is
    # half the truth doubles the loop gain: the limit cycle the paper's learning
    # flight starts from.
    ParamSpec("NDI_KP_RP", 64.0, 1.0, 400.0, "roll/pitch attitude gain Kp, 1/s^2 (eqs. 8-9)"),
    ParamSpec("NDI_KD_RP", 14.4, 0.5, 60.0, "roll/pitch rate gain Kd, 1/s (eqs. 8-9)"),
    ParamSpec("NDI_KP_Y", 4.0, 0.1, 100.0, "yaw attitude gain Kp, 1/s^2 (eq. 10)"),
    ParamSpec("NDI_KD_Y", 3.6, 0.1, 30.0, "yaw rate gain Kd, 1/s (eq. 10)"),
    ParamSpec("NDI_KI_RP", 40.0, 0.0, 300.0, "roll/pitch attitude integral gain, 1/s^3"),
    ParamSpec("NDI_KI_Y", 2.0, 0.0, 50.0, "yaw attitude integral gain, 1/s^3"),
    ParamSpec(COMMIT, 0.0, -1.0, 1.0, "write 1: apply the staged NDI_* model atomically",
              integer=True),
    ParamSpec("EXC_ENABLE", 0.0, 0.0, 1.0, "1: add the orthogonal multisine to the motors",
              integer=True),
    ParamSpec("EXC_AMP_RP", 40.0, 0.0, 200.0, "multisine amplitude on roll/pitch motors, us"),
    ParamSpec("EXC_AMP_Y", 60.0, 0.0, 200.0, "multisine amplitude when yaw is excited, us"),
    ParamSpec("EXC_AXES", 3.0, 1.0, 7.0, "excited axes, bitmask: 1 roll, 2 pitch, 4 yaw",
              integer=True),
    ParamSpec("EXC_PERIOD", 10.0, 2.0, 60.0, "multisine period T, s (harmonics of 1/T)"),
    ParamSpec("EXC_FMIN", 0.1, 0.01, 5.0, "lowest multisine frequency, Hz"),
    ParamSpec("EXC_FMAX", 1.5, 0.1, 10.0, "highest multisine frequency, Hz"),
    ParamSpec("FTR_ADAPT", 0.0, 0.0, 1.0, "1: onboard estimates stream into the NDI",
              integer=True),
    ParamSpec("FTR_LAMBDA", 0.999, 0.9, 1.0, "onboard FTR forgetting factor per sample"),
    ParamSpec("SYS_FAILURE_EN", 0.0, 0.0, 1.0, "1: allow MAV_CMD_INJECT_FAILURE",
              integer=True),
    ParamSpec("FAIL_MOT_SCALE", 0.7, 0.0, 1.0, "motor effectiveness under FAILURE_TYPE_WRONG"),
)


@dataclass(frozen=True)
class SetResult:
    accepted: bool
    value: float
    message: str = ""


class ParameterStore:
    """Thread-safe named parameters; model values staged until ``NDI_COMMIT``."""

    def __init__(
        self,
        model: RegressionModel,
        initial_model: ModelParams,
        commit_check=None,
        overrides: dict[str, float] | None = None,
    ) -> None:
        self.model = model
        self._lock = threading.Lock()
        self._commit_check = commit_check
        model_specs = tuple(
            ParamSpec(
                model_param_name(p),
                initial_model.value(model, p),
                -10.0,
                10.0,
                f"NDI model {p} ({'1/s' if p.startswith('A') else 'rad/s^2 per us'}),"
                " staged until NDI_COMMIT",
            )
            for p in model.parameter_names
        )
        self.specs = {s.name: s for s in model_specs + _FIXED_SPECS}
        self._values = {s.name: float(s.default) for s in self.specs.values()}
        self._committed_model = initial_model
        self._commits = 0
        for name, value in (overrides or {}).items():
            result = self.set(name, value)
            if not result.accepted:
                raise ValueError(f"bad parameter override {name}={value}: {result.message}")

    # -- reading -----------------------------------------------------------------------
    def names(self) -> list[str]:
        return list(self.specs)

    def get(self, name: str) -> float:
        with self._lock:
            return self._values[name]

    def snapshot(self) -> dict[str, float]:
        with self._lock:
            return dict(self._values)

    @property
    def committed_model(self) -> ModelParams:
        """The model the NDI should fly (changes only on a successful commit)."""
        with self._lock:
            return self._committed_model

    @property
    def commits(self) -> int:
        """Commits applied so far. Unlike the ``NDI_COMMIT`` read-back (-1 after a
        refused commit) it only ever counts up, so a refused commit is not a change."""
        with self._lock:
            return self._commits

    def staged_model(self) -> ModelParams:
        with self._lock:
            values = {p: self._values[model_param_name(p)] for p in self.model.parameter_names}
            return self._committed_model.with_values(self.model, values)

    # -- writing -----------------------------------------------------------------------
    def set(self, name: str, value: float) -> SetResult:
        spec = self.specs.get(name)
        if spec is None:
            return SetResult(False, float("nan"), f"unknown parameter {name!r}")
        try:
            value = float(value)
        except (TypeError, ValueError):
            return SetResult(False, self.get(name), f"{name}: not a number")
        if value != value or not spec.minimum <= value <= spec.maximum:
            return SetResult(
                False, self.get(name), f"{name}={value} outside [{spec.minimum}, {spec.maximum}]"
            )
        if spec.integer:
            value = float(round(value))
        if name == COMMIT:
            return self._commit() if value == 1.0 else SetResult(False, self.get(name),
                                                                  "write 1 to commit")
        with self._lock:
            self._values[name] = value
        return SetResult(True, value)

    def reflect_model(self, flown: ModelParams) -> None:
        """The NDI now flies ``flown`` without a commit (FTR_ADAPT adopted it onboard):
        the NDI_* read-backs and the committed model show it, so a station reading the
        parameters sees what is flown. Values staged but not committed are replaced;
        the commit count does not move (nothing was committed)."""
        with self._lock:
            for p in self.model.parameter_names:
                self._values[model_param_name(p)] = flown.value(self.model, p)
            self._committed_model = flown

    def _commit(self) -> SetResult:
        staged = self.staged_model()
        problems = self._commit_check(staged) if self._commit_check else []
        with self._lock:
            if problems:
                self._values[COMMIT] = -1.0
                return SetResult(False, -1.0, "model refused: " + "; ".join(problems))
            self._committed_model = staged
            self._commits += 1
            self._values[COMMIT] = float(self._commits)
            return SetResult(True, float(self._commits))
