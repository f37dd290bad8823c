"""The vehicle's parameter store over the contract's table (``gcs.contract.parameters``).

A set outside a parameter's range is refused and the old value kept (the PARAM
protocol answers with it). Model parameters are staged; ``NDI_COMMIT = 1`` checks the
staged model (``commit_check``, ``gcs.controller.mixer.check_model`` in the firmware)
and applies all of it at once, or none of it: the NDI never runs half an old model
and half a new one.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

from gcs.contract.parameters import COMMIT, model_param_name, parameter_table
from gcs.estimator.model import ModelParams, RegressionModel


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
        self.specs = parameter_table(model, initial_model)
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
        if not spec.accepts(value):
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
