"""Held-out comparison, K-fold over children: how well each model predicts the next attempt.

For every fold the models are fitted on the other folds' children and predict each held-out
child's attempts one step ahead (from that child's earlier steps only):

- ``fitted``: the AT-POMDP with the parameters fitted on the training children;
- ``start``: the AT-POMDP with the starting parameters and the tutor's deployed initial belief;
- ``pyBKT``: Bayesian Knowledge Tracing (pyBKT, the field's standard), one skill, a learning
  rate per help action (``multilearn``), fitted by its EM on the same training children. pyBKT
  is the optional extra ``atpomdp[bkt]`` (it holds numpy and scikit-learn back); without it
  the comparison has the other three models and says so (:func:`bkt_available`);
- ``majority``: the training children's observation frequencies, the same for every attempt.

Measures: ``observation_logloss``, the mean negative log-probability of the observation
(right/wrong x slow/medium/fast) over the attempts whose speed the deployed rule classified
(past its warm-up); ``correct_logloss`` and ``correct_auc``, of the correctness of every
attempt. BKT predicts correctness only; for the observation log-loss its correctness
probability is spread over the speeds by the training children's speed frequencies given
correctness (and the same for ``majority``), which is stated wherever the table is shown.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from sklearn.metrics import roc_auc_score

from atpomdp.domain.params import ATPOMDPParams
from atpomdp.fitting.estimator import ATPOMDPEstimator, _predictions
from atpomdp.fitting.parameters import InitialMode, ParameterSpace
from atpomdp.fitting.sequences import ATTEMPT, ChildSequences

MODELS = ("fitted", "start", "pyBKT", "majority")
_FLOOR = 1e-12
#: How to install the pyBKT baseline.
BKT_INSTALL = "pip install 'atpomdp[bkt]'"
#: Said wherever the comparison is shown without pyBKT.
BKT_MISSING = f"pyBKT is not installed, so the comparison leaves it out ({BKT_INSTALL})."


def bkt_available() -> bool:
    """Whether pyBKT can be imported (it is the optional extra ``atpomdp[bkt]``)."""
    try:
        import pyBKT.models  # noqa: F401
    except ImportError:
        return False
    return True


@dataclass(frozen=True)
class HeldOutScore:
    """One model's held-out scores over all folds (lower log-loss and higher AUC are better)."""

    model: str
    attempts: int
    observation_logloss: float
    correct_logloss: float
    correct_auc: float


def cross_validate(
    seqs: ChildSequences,
    start: ATPOMDPParams,
    *,
    folds: int = 5,
    seed: int = 0,
    free: Sequence[str] | None = None,
    initial: InitialMode = "fit",
    method: Literal["direct", "em"] = "direct",
) -> list[HeldOutScore]:
    """The models' scores, each attempt predicted by a model that never saw its child (all four
    of :data:`MODELS`, or all but pyBKT when it is not installed)."""
    if isinstance(folds, bool) or not isinstance(folds, int) or not 2 <= folds <= len(seqs):
        raise ValueError(
            f"The 'folds' of a cross-validation must be an integer in 2..{len(seqs)} (the number "
            "of children). "
            f"Got {folds!r} instead."
        )
    order = np.random.default_rng(seed).permutation(len(seqs))
    n_sp = len(start.speed_obs)
    with_bkt = bkt_available()
    models = [m for m in MODELS if with_bkt or m != "pyBKT"]
    parts: dict[str, list[np.ndarray]] = {m: [] for m in models}
    observed: list[np.ndarray] = []
    known: list[np.ndarray] = []
    for fold in np.array_split(order, folds):
        train = seqs.subset(np.setdiff1d(order, fold))
        test = seqs.subset(np.sort(fold))
        estimator = ATPOMDPEstimator(
            start, free=free, initial=initial, method=method, intervals=None
        ).fit(train)
        parts["fitted"].append(estimator.predict_proba(test)[0])
        start_space = ParameterSpace(start, free=(), initial="deployed")
        parts["start"].append(_predictions(start_space, start_space.theta0, test)[0])
        if with_bkt:
            speed_given_correct = _speed_frequencies(train, n_sp)
            p_correct = _bkt_predictions(train, test, start, seed)[:, None]
            parts["pyBKT"].append(
                np.concatenate(
                    [
                        p_correct * speed_given_correct[:n_sp],
                        (1 - p_correct) * speed_given_correct[n_sp:],
                    ],
                    axis=1,
                )
            )
        parts["majority"].append(
            np.broadcast_to(_observation_frequencies(train, 2 * n_sp), (test.n_attempts, 2 * n_sp))
        )
        mask = test.step == ATTEMPT
        observed.append(test.observation[mask])
        known.append(test.speed_known[mask])
    obs = np.concatenate(observed)
    speed_known = np.concatenate(known)
    right = obs < n_sp
    scores = []
    for model in models:
        probs = np.concatenate(parts[model])
        p_obs = np.clip(probs[np.arange(len(obs)), obs], _FLOOR, 1.0)
        p_right = np.clip(probs[:, :n_sp].sum(axis=1), _FLOOR, 1 - _FLOOR)
        p_actual = np.where(right, p_right, 1 - p_right)
        auc = float(roc_auc_score(right, p_right)) if 0 < right.sum() < len(right) else float("nan")
        scores.append(
            HeldOutScore(
                model=model,
                attempts=int(len(obs)),
                observation_logloss=float(-np.log(p_obs[speed_known]).mean())
                if speed_known.any()
                else float("nan"),
                correct_logloss=float(-np.log(p_actual).mean()),
                correct_auc=auc,
            )
        )
    return scores


def _observation_frequencies(seqs: ChildSequences, n_obs: int) -> np.ndarray:
    obs = seqs.observation[(seqs.step == ATTEMPT) & seqs.speed_known]
    counts = np.bincount(obs, minlength=n_obs).astype(float) + 1.0  # add-one: no zero probability
    return counts / counts.sum()


def _speed_frequencies(seqs: ChildSequences, n_sp: int) -> np.ndarray:
    """P(speed | correctness) laid out over the observations, (2 SP,): each half sums to 1."""
    freq = _observation_frequencies(seqs, 2 * n_sp).reshape(2, n_sp)
    return (freq / freq.sum(axis=1, keepdims=True)).ravel()


def bkt_frame(seqs: ChildSequences, params: ATPOMDPParams) -> pandas.DataFrame:  # type: ignore[name-defined]  # noqa: F821
    """The attempts as pyBKT's data frame: one skill, the help action as ``multilearn`` column."""
    import pandas as pd

    rows, cols = np.nonzero(seqs.step == ATTEMPT)  # row-major: each child's attempts in order
    n_sp = len(params.speed_obs)
    return pd.DataFrame(
        {
            "order_id": np.arange(len(rows)),
            "user_id": [seqs.student_ids[r] for r in rows],
            "skill_name": "long division",
            "correct": (seqs.observation[rows, cols] < n_sp).astype(int),
            "help": [params.actions[a] for a in seqs.action[rows, cols]],
        }
    )


def _bkt_predictions(
    train: ChildSequences, test: ChildSequences, params: ATPOMDPParams, seed: int
) -> np.ndarray:
    """pyBKT's P(correct) for each held-out attempt, in the order of ``test``'s attempts."""
    try:
        from pyBKT.models import Model
    except ImportError as exc:
        raise ModuleNotFoundError(
            f"The pyBKT baseline needs the pyBKT package, an optional extra: {BKT_INSTALL}."
        ) from exc

    model = Model(seed=seed, num_fits=3, parallel=False)
    training = bkt_frame(train, params)
    held_out = bkt_frame(test, params)
    # A help action no training child received has no learning rate: it counts as no-action.
    seen = set(training["help"])
    held_out["help"] = [h if h in seen else params.actions[0] for h in held_out["help"]]
    with warnings.catch_warnings():  # pyBKT's own deprecation notices from numpy and pandas
        warnings.simplefilter("ignore", DeprecationWarning)
        warnings.simplefilter("ignore", FutureWarning)
        warnings.filterwarnings("ignore", category=Warning, module="pyBKT")
        model.fit(data=training, multilearn="help")
        predicted = model.predict(data=held_out)
    return predicted.sort_values("order_id")["correct_predictions"].to_numpy(dtype=float)
