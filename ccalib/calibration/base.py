"""The calibrator protocol shared by CC-DISC, CC-NN and their variants, and their base class.

A calibrator maps a batch of observations to per-action offsets ``delta(s, a)``;
the calibrated policy acts greedily on ``Q(s, a) - delta(s, a)`` (thesis §4.6.2, step 5).
The evaluation engine relies only on the protocols; :class:`BaseCalibrator` holds what CC-DISC
and CC-NN share: scoring in ``fit`` (Algorithms 1 and 2, line 1), the input checks of
``fit_scores``, ``get_params`` read off the constructor, and the save/load shells.
"""

from __future__ import annotations

import inspect
import os
import time
import typing
from typing import Any, NamedTuple, Protocol, Self, runtime_checkable

import numpy as np

from ccalib.calibration.checks import ParamError, check_int
from ccalib.calibration.choices import ScoreKind, TargetKind
from ccalib.calibration.io import load_calibrator, save_calibrator
from ccalib.calibration.scores import QFunction, calibration_scores
from ccalib.calibration.transitions import Transitions

__all__ = [
    "AdaptiveCalibrator",
    "BaseCalibrator",
    "Calibrator",
    "Param",
    "QFunction",
    "calibrated_actions",
]


@runtime_checkable
class Calibrator(Protocol):
    """A fitted conformal calibrator."""

    n_actions: int

    def offsets(self, obs: np.ndarray) -> np.ndarray:
        """(B, obs_dim) -> (B, n_actions) corrections ``delta(s, a)``."""
        ...

    def offsets_with_fallback(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Like :meth:`offsets`, plus a (B, n_actions) bool mask: True where the
        offset is the fallback (uncalibrated region)."""
        ...


@runtime_checkable
class AdaptiveCalibrator(Calibrator, Protocol):
    """A calibrator whose offsets are updated online at test time (thesis §5.3.5).

    The evaluation engine runs many independent groups at once (one group per shift
    value); each group has its own online state, reset when the group starts, and
    carried across that group's episodes.
    """

    def start(self, n_groups: int) -> object:
        """Fresh online state for ``n_groups`` groups, every group at the fitted offsets."""
        ...

    def online_offsets(
        self, state: object, obs: np.ndarray, groups: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(B, obs_dim), (B,) int group ids -> ((B, n_actions) offsets, fallback mask)."""
        ...

    def update(
        self,
        state: object,
        obs: np.ndarray,
        actions: np.ndarray,
        q_taken: np.ndarray,
        targets: np.ndarray,
        groups: np.ndarray,
    ) -> None:
        """Online update after one step of every env in the batch.

        ``obs`` (B, obs_dim) states acted in, ``actions`` (B,), ``q_taken`` (B,) =
        Q(s, a), ``targets`` (B,) TD targets y = r + gamma (1 - terminated) max Q(s', .),
        ``groups`` (B,). Update rule: delta <- delta + eta_t (1[y < Q - delta] - alpha).
        """
        ...


def calibrated_actions(
    cal: Calibrator, q: np.ndarray, obs: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The calibrated greedy policy's actions at (B, obs_dim) states ``obs`` with (B,
    n_actions) Q-values ``q``: ((B,) argmax_a [Q(s, a) - delta(s, a)] in float64, first index
    on ties; (B, n_actions) fallback mask). The calibrator's ``select_actions`` when it has
    one (:meth:`BaseCalibrator.select_actions`), else its offsets."""
    select = getattr(cal, "select_actions", None)
    if select is not None:
        actions, fb = select(q, obs)
        return np.asarray(actions), np.asarray(fb)
    off, fb = cal.offsets_with_fallback(obs)
    return (np.asarray(q, dtype=np.float64) - off).argmax(axis=1), np.asarray(fb)


class Param(NamedTuple):
    """One constructor parameter: its default and its (resolved) type annotation."""

    default: Any
    annotation: Any


_INIT_PARAMS: dict[type, dict[str, Param]] = {}


def _init_params(cls: type) -> dict[str, Param]:
    """Named ``__init__`` parameters of ``cls``, base classes first (see
    :meth:`BaseCalibrator.init_params`); computed once per class."""
    if cls in _INIT_PARAMS:
        return _INIT_PARAMS[cls]
    chain: list[type] = []
    for klass in cls.__mro__:
        if klass is BaseCalibrator or klass is object:
            break
        init = klass.__dict__.get("__init__")
        if init is None:
            continue
        chain.append(klass)
        kinds = {p.kind for p in inspect.signature(init).parameters.values()}
        if inspect.Parameter.VAR_KEYWORD not in kinds:
            break  # this __init__ takes no **kwargs: the parents' parameters are not passed on
    out: dict[str, Param] = {}
    for klass in reversed(chain):
        init = klass.__dict__["__init__"]
        hints = typing.get_type_hints(init)
        for name, p in list(inspect.signature(init).parameters.items())[1:]:
            if p.kind in (inspect.Parameter.VAR_POSITIONAL, inspect.Parameter.VAR_KEYWORD):
                continue
            out[name] = Param(p.default, hints.get(name, Any))
    _INIT_PARAMS[cls] = out
    return out


def _jsonable(value: Any) -> Any:
    return [_jsonable(v) for v in value] if isinstance(value, tuple | list) else value


class BaseCalibrator:
    """What CC-DISC and CC-NN share; implements :class:`Calibrator`.

    Subclasses store every constructor argument as an attribute of the same name (checked and
    normalised), so :meth:`get_params` can read them back, scikit-learn style. A subclass whose
    ``__init__`` takes ``**kwargs`` passes them to its parent's and adds its own parameters.
    Hooks: ``_fit`` (calibrate from checked arrays), ``offsets_with_fallback``, and for files
    ``_save_meta`` / ``_save_arrays`` / ``_restore``.
    """

    score: ScoreKind
    target: TargetKind
    truncation_as_terminal: bool
    n_actions: int = 0
    obs_dim: int = 0
    fit_seconds_: float = 0.0
    _fitted: bool = False

    # ------------------------------------------------------------------ parameters
    @classmethod
    def init_params(cls) -> dict[str, Param]:
        """Ordered ``{name: Param(default, annotation)}`` of the constructor's named
        parameters (those of the parents an ``**kwargs`` passes on come first)."""
        return dict(_init_params(cls))

    def get_params(self) -> dict[str, Any]:
        """Constructor arguments as a JSON-able dict (tuples become lists);
        ``type(self)(**self.get_params())`` rebuilds an unfitted copy."""
        return {name: _jsonable(getattr(self, name)) for name in _init_params(type(self))}

    # ------------------------------------------------------------------ fitting
    def fit(self, t: Transitions, q_fn: QFunction, gamma: float) -> Self:
        """Score the transitions with ``q_fn`` (the online network) and calibrate."""
        start = time.perf_counter()
        eps, valid, n_actions = calibration_scores(
            t, q_fn, gamma, self.score, self.target, self.truncation_as_terminal
        )
        return self.fit_scores(t.obs, t.actions, eps, n_actions, valid, _start=start)

    def fit_scores(
        self,
        obs: np.ndarray,
        actions: np.ndarray,
        eps: np.ndarray,
        n_actions: int,
        valid: np.ndarray | None = None,
        _start: float | None = None,
    ) -> Self:
        """Calibrate from precomputed scores: ``obs`` (N, d), ``actions`` (N,), ``eps`` (N,).

        ``valid`` (N,) bool marks the scores to use (all by default).
        """
        start = time.perf_counter() if _start is None else _start
        x = np.asarray(obs, dtype=np.float64)
        if x.ndim != 2 or x.shape[0] == 0:
            raise ValueError(f"obs must be a non-empty (N, obs_dim) array, got shape {x.shape}")
        a = np.asarray(actions, dtype=np.int64)
        e = np.asarray(eps, dtype=np.float64)
        ok = np.ones(x.shape[0], bool) if valid is None else np.asarray(valid, dtype=bool)
        if a.shape != (x.shape[0],) or e.shape != a.shape or ok.shape != a.shape:
            raise ValueError("obs, actions, eps and valid must have matching lengths")
        if not ok.any():
            raise ValueError("no valid scores to calibrate on (all episodes incomplete?)")
        self.n_actions = check_int("n_actions", n_actions, 1)
        if a.min() < 0 or a.max() >= self.n_actions:
            raise ValueError(f"actions must lie in [0, {self.n_actions}), got {a.min()}..{a.max()}")
        self.obs_dim = x.shape[1]
        self._fit(x, a, e, ok)
        self.fit_seconds_ = time.perf_counter() - start
        self._fitted = True
        return self

    def _fit(self, x: np.ndarray, a: np.ndarray, e: np.ndarray, ok: np.ndarray) -> None:
        """Calibrate from checked (N, d) float64 states, (N,) int64 actions, (N,) float64
        scores and the (N,) bool mask of valid scores; ``n_actions`` and ``obs_dim`` are set."""
        raise NotImplementedError

    # ------------------------------------------------------------------ inference
    def _check_fitted(self) -> None:
        if not self._fitted:
            raise RuntimeError(f"{type(self).__name__} is not fitted: call fit(t, q_fn, gamma)")

    def offsets_with_fallback(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B, obs_dim) -> ((B, n_actions) offsets, (B, n_actions) bool fallback mask)."""
        raise NotImplementedError

    def offsets(self, obs: np.ndarray) -> np.ndarray:
        """(B, obs_dim) -> (B, n_actions) corrections delta(s, a)."""
        return self.offsets_with_fallback(obs)[0]

    def select_actions(self, q: np.ndarray, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B, n_actions) Q-values and (B, obs_dim) states -> ((B,) int64 greedy actions
        argmax_a [Q(s, a) - delta(s, a)] in float64, first index on ties; (B, n_actions) bool
        fallback mask of :meth:`offsets_with_fallback`). A subclass may find the same actions
        and mask without computing every offset (CC-NN)."""
        off, fb = self.offsets_with_fallback(obs)
        return (np.asarray(q, dtype=np.float64) - off).argmax(axis=1), fb

    def summary(self) -> dict[str, Any]:
        """Plain JSON-able description of the fitted calibrator."""
        raise NotImplementedError

    # ------------------------------------------------------------------ files
    def _save_meta(self) -> dict[str, Any]:
        """JSON-able fitted state beyond params, n_actions, obs_dim and fit_seconds."""
        return {}

    def _save_arrays(self) -> dict[str, np.ndarray]:
        """The fitted arrays, by name."""
        raise NotImplementedError

    def _restore(self, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
        """Set the fitted state from what :meth:`_save_meta` / :meth:`_save_arrays` wrote;
        KeyError / TypeError for a missing entry, ValueError for inconsistent arrays."""
        raise NotImplementedError

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the fitted calibrator to directory ``path`` (npz + json, no pickle)."""
        self._check_fitted()
        meta = {
            "params": self.get_params(),
            "n_actions": self.n_actions,
            "obs_dim": self.obs_dim,
            "fit_seconds": self.fit_seconds_,
            **self._save_meta(),
        }
        save_calibrator(path, type(self).__name__, meta, self._save_arrays())

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Self:
        """Read a calibrator written by :meth:`save`; ValueError on a corrupt file."""
        meta, arrays = load_calibrator(path, cls.__name__)
        try:
            cal = cls(**meta["params"])
            cal.n_actions, cal.obs_dim = int(meta["n_actions"]), int(meta["obs_dim"])
            cal.fit_seconds_ = float(meta["fit_seconds"])
            cal._restore(meta, arrays)
        except (KeyError, TypeError) as err:
            raise ValueError(f"{path}: calibrator file is incomplete ({err!r})") from err
        except ParamError:
            raise
        except ValueError as err:
            raise ValueError(f"{path}: {err}") from err
        cal._fitted = True
        return cal
