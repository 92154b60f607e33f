"""Scalar metrics shared by the evaluations."""

from __future__ import annotations

import numpy as np
from scipy.stats import rankdata


def roc_auc(scores, labels) -> float:
    """Area under the ROC curve of ``scores`` as a classifier of binary ``labels`` (ties count one half).

    Raises ``ValueError`` when ``labels`` hold only one class (the AUC is undefined).
    """
    scores = np.asarray(scores, np.float64).ravel()
    labels = np.asarray(labels).ravel() > 0.5
    pos, neg = labels.sum(), (~labels).sum()
    if pos == 0 or neg == 0:
        raise ValueError("roc_auc needs both positive and negative labels")
    ranks = rankdata(scores)  # average ranks for ties
    return float((ranks[labels].sum() - pos * (pos + 1) / 2) / (pos * neg))


def linear_probe_auc(train_x, train_y, test_x, test_y, ridge: float = 1e-3) -> float:
    """ROC-AUC on ``test_x: [M, D]`` of a ridge-regression probe fitted on ``train_x: [N, D]`` to the binary
    ``train_y: [N]`` (targets ``+-1``, features standardised on the training rows, penalty ``ridge`` per row).

    A reading of how far a reward is held *linearly* in a set of features, not a goal: a goal space's own goal can
    express less (the lattice's is an upper set, ``g <= x`` in every coordinate) or, through its energy, more.
    With few distinct observations (GridWorld's 252 cells) a probe of hundreds of coordinates separates nearly any
    labelling; it says most where observations are many.
    Raises ``ValueError`` on mismatched shapes or labels of one class.
    """
    train_x = np.asarray(train_x, np.float64)
    test_x = np.asarray(test_x, np.float64)
    train_y = np.asarray(train_y).ravel() > 0.5
    if train_x.ndim != 2 or test_x.ndim != 2 or train_x.shape[1] != test_x.shape[1]:
        raise ValueError(f"features must be [N, D] and [M, D], got {train_x.shape} and {test_x.shape}")
    if len(train_y) != len(train_x) or np.asarray(test_y).size != len(test_x):
        raise ValueError("one label per row of features is needed")
    if train_y.all() or not train_y.any():
        raise ValueError("linear_probe_auc needs both positive and negative training labels")
    mean, std = train_x.mean(0), train_x.std(0) + 1e-6
    a = np.c_[(train_x - mean) / std, np.ones(len(train_x))]  # f64[N, D + 1]
    gram = a.T @ a + ridge * len(a) * np.eye(a.shape[1])
    w = np.linalg.solve(gram, a.T @ np.where(train_y, 1.0, -1.0))
    return roc_auc(np.c_[(test_x - mean) / std, np.ones(len(test_x))] @ w, test_y)
