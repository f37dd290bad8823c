"""The vehicle's parameter store over the contract's table (``gcs.contract.parameters``).

A set the contract refuses (out of range, not a number, not whole for an integer
parameter, a read-only parameter) is refused and the old value kept (the PARAM
protocol answers with it). Model parameters are staged; ``NDI_COMMIT = 1`` checks the
staged model (``commit_check``, ``gcs.controller.mixer.check_model`` in the firmware)
and applies all of it at once, or none of it: the NDI never runs half an old model
and half a new one.

``NDI_COMMIT`` is derived, not stored: it reads 1 while the staged model is the one
committed (nothing to apply), 0 while they differ. A commit with nothing to apply is
no commit (the write is answered 1 and ``NDI_COMMITS`` does not move), which makes
``NDI_COMMIT = 1`` idempotent: a client that repeats the write because it missed the
answer cannot commit twice.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from gcs.contract.excitation import excitation_refusal
from gcs.contract.parameters import (
    COMMIT,
    COMMITS,
    EXCITATION_SHAPE,
    model_param_name,
    parameter_table,
    value_text,
)
from gcs.estimator.model import ModelParams, RegressionModel


@dataclass(frozen=True)
class SetResult:
    """What a set did: ``accepted``, the value the parameter now holds, and, refused,
    why (``message``: ``<name>=<value> <why>``, the STATUSTEXT after ``PARAM ``)."""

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
        self._model_names = [model_param_name(p) for p in model.parameter_names]
        self._values = {s.name: float(s.default) for s in self.specs.values()}
        self._committed_model = initial_model
        self._committed = self._staged_values()
        self._commits = 0
        self._version = 0  # counts every change; the read-backs are derived once for each
        self._derived_version = -1
        for name, value in (overrides or {}).items():
            result = self.set(name, value)
            if not result.accepted:
                raise ValueError(f"bad parameter override {name}={value}: {result.message}")

    # -- reading -----------------------------------------------------------------------
    def names(self) -> list[str]:
        return list(self.specs)

    def get(self, name: str) -> float:
        with self._lock:
            self._derive()
            return self._values[name]

    def snapshot(self) -> dict[str, float]:
        with self._lock:
            self._derive()
            return dict(self._values)

    @property
    def committed_model(self) -> ModelParams:
        """The model the NDI should fly (changes only on a successful commit)."""
        with self._lock:
            return self._committed_model

    @property
    def version(self) -> int:
        """Changes so far (a set, a commit, a model reflected): what is derived from the
        parameters need not be derived again while it stands (the control loop reads
        them every tick)."""
        return self._version

    @property
    def commits(self) -> int:
        """Commits applied so far (``NDI_COMMITS``); only ever counts up."""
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
        why = spec.refusal(value)
        if why is not None:
            return SetResult(False, self.get(name), f"{name}={spec.text(value)} {why}")
        if name == COMMIT:
            if value == 1.0:
                return self._commit()
            now = self.get(COMMIT)
            if now == value:
                return SetResult(True, now)  # 0 while something is staged: nothing to do
            return SetResult(False, now, f"{COMMIT}=0 changes nothing: the staged model is "
                                         "the one flown (write 1 to commit)")
        if name in EXCITATION_SHAPE:
            with self._lock:
                trial = {**self._values, name: value}
            why = excitation_refusal(trial)
            if why is not None:
                return SetResult(False, self.get(name), f"{name}={spec.text(value)}: {why}")
        with self._lock:
            self._values[name] = value
            self._version += 1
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
            self._committed = self._staged_values()
            self._version += 1

    # -- internals (with the lock held) ------------------------------------------------
    def _staged_values(self) -> tuple[float, ...]:
        """The staged model as the wire carries it (float32): a value read and written
        back unchanged is the same value, whatever float64 it started as."""
        return tuple(np.float32([self._values[n] for n in self._model_names]).tolist())

    def _derive(self) -> None:
        """The read-only read-backs: NDI_COMMIT (staged = committed) and NDI_COMMITS."""
        if self._derived_version == self._version:
            return
        self._values[COMMIT] = 1.0 if self._staged_values() == self._committed else 0.0
        self._values[COMMITS] = float(self._commits)
        self._derived_version = self._version

    def _commit(self) -> SetResult:
        staged = self.staged_model()
        with self._lock:
            values = self._staged_values()
            if values == self._committed:
                return SetResult(True, 1.0)  # nothing to apply: no second commit
        problems = self._commit_check(staged) if self._commit_check else []
        with self._lock:
            if problems:
                return SetResult(False, self._read(COMMIT), f"{COMMIT}={value_text(1.0, True)} "
                                 "model refused: " + "; ".join(problems))
            if self._staged_values() != values:  # restaged meanwhile: check that one
                return SetResult(False, self._read(COMMIT),
                                 f"{COMMIT}=1 refused: the staged model changed while "
                                 "it was checked; commit again")
            self._committed_model = staged
            self._committed = values
            self._commits += 1
            self._version += 1
            return SetResult(True, 1.0)

    def _read(self, name: str) -> float:
        self._derive()
        return self._values[name]
