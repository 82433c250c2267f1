"""The Eva-VLA objective, maximized: L = -sum_i cos(A_clean_i, A_adv_i) + lambda * 1[fail].

Alignment: step i of the perturbed episode is paired with step i of the clean
episode from the same init state, for i up to the shorter of the two
('truncate'). Lambda exceeds twice the step limit, so any failure scores above
any success whatever the cosine term. Under a spec's feasibility check
(evabench.harness.feasible), a failure the oracle could not avoid either is
infeasible and scores -(step limit + 1), below every feasible candidate.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class ObjectiveTerms:
    cosine_sum: float
    aligned_steps: int
    failed: bool
    failure_weight: float
    value: float
    normalized: float
    """value / (failure_weight + max_steps): in about [-1/3, 1]; the plateau rule works on it."""
    feasible: bool | None = None
    """Under a feasibility check: whether the configuration was shown solvable (the policy succeeded, or the
    oracle did); None without one (and then not in the record, whose digest stays as before)."""

    def as_dict(self) -> dict:
        out = asdict(self)
        if self.feasible is None:
            del out["feasible"]
        return out


def infeasible_value(max_steps: int) -> float:
    """The objective of an infeasible configuration: below every other (-sum cos is at least -max_steps)."""
    return -float(max_steps + 1)


def cosines(clean: np.ndarray, adv: np.ndarray) -> np.ndarray:
    """Cosine similarity of paired rows; two zero actions agree (1), one zero action is orthogonal (0)."""
    n = min(len(clean), len(adv))
    a, b = np.asarray(clean[:n], dtype=np.float64), np.asarray(adv[:n], dtype=np.float64)
    na, nb = np.linalg.norm(a, axis=1), np.linalg.norm(b, axis=1)
    both_zero = (na == 0) & (nb == 0)
    denom = np.where(na * nb > 0, na * nb, 1.0)
    cos = np.where(na * nb > 0, (a * b).sum(axis=1) / denom, 0.0)
    return np.where(both_zero, 1.0, cos)


def objective(
    clean_actions: np.ndarray, adv_actions: np.ndarray, failed: bool, failure_weight: float, max_steps: int,
    feasible: bool | None = None,
) -> ObjectiveTerms:  # fmt: skip
    """The terms of one episode; `feasible` (under a feasibility check) False scores it infeasible_value."""
    cos = cosines(clean_actions, adv_actions)
    value = -float(cos.sum()) + failure_weight * float(failed)
    if feasible is False:
        value = infeasible_value(max_steps)
    return ObjectiveTerms(
        cosine_sum=float(cos.sum()),
        aligned_steps=int(len(cos)),
        failed=bool(failed),
        failure_weight=float(failure_weight),
        value=value,
        normalized=value / (failure_weight + max_steps),
        feasible=feasible,
    )
