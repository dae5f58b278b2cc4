"""Ranking agents from paired episodes: the Bradley-Terry model.

Two agents evaluated on the same seeds meet on every episode index both ran: where one
succeeded and the other failed, the one that succeeded won (pairs that agree say nothing
about which is better, as in McNemar's test). The Bradley-Terry model (R. A. Bradley and
M. E. Terry, Biometrika 39, 1952) gives each agent a log-strength theta, with

    P(i beats j) = 1 / (1 + exp(theta_j - theta_i)),

and so ranks agents that never met directly through those they both met (RoboArena ranks
policies from pairwise A/B episodes the same way). The fit maximises the likelihood with a
weak Gaussian prior on theta (`prior_var`), which keeps the estimate finite for an agent
that won (or lost) every pair; its uncertainty is the Laplace approximation (the inverse
Hessian at the optimum). Scores are centred on the agents' mean, and the 95% interval of
each is for its difference from that mean.

Only agents connected through won pairs can be put on one scale: `bradley_terry` ranks the
largest group of agents linked by discordant pairs and leaves the others out.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["Strength", "bradley_terry", "connected_group"]

# Prior variance of a log-strength: a standard deviation of 3 allows odds of 400:1 between
# two agents two standard deviations apart, and decides nothing that data do not.
PRIOR_VAR = 9.0
_Z95 = 1.959963984540054
_MAX_NEWTON = 100


@dataclass(frozen=True)
class Strength:
    """An agent's centred log-strength, its 95% interval, and its rank (1: strongest)."""

    score: float
    ci95: tuple[float, float]
    rank: int


def connected_group(names: Sequence[str], wins: Mapping[tuple[str, str], int]) -> list[str]:
    """The largest set of `names` linked by pairs with at least one win between them (in
    the order of `names`); empty when no pair has a win."""
    links: dict[str, set[str]] = {n: set() for n in names}
    for (a, b), count in wins.items():
        if count > 0 and a != b and a in links and b in links:
            links[a].add(b)
            links[b].add(a)
    best: set[str] = set()
    seen: set[str] = set()
    for start in names:
        if start in seen or not links[start]:
            continue
        group, frontier = {start}, [start]
        while frontier:
            for other in links[frontier.pop()]:
                if other not in group:
                    group.add(other)
                    frontier.append(other)
        seen |= group
        if len(group) > len(best):
            best = group
    return [n for n in names if n in best]


def bradley_terry(
    names: Sequence[str],
    wins: Mapping[tuple[str, str], int],
    *,
    prior_var: float = PRIOR_VAR,
) -> dict[str, Strength]:
    """Strengths of the agents in the largest connected group of `names`, from `wins`
    ((a, b) -> how often a beat b). Agents outside that group are left out."""
    group = connected_group(names, wins)
    if len(group) < 2:
        return {}
    index = {n: i for i, n in enumerate(group)}
    k = len(group)
    w = np.zeros((k, k))
    for (a, b), count in wins.items():
        if a in index and b in index and a != b:
            w[index[a], index[b]] += count
    games = w + w.T
    theta = np.zeros(k)
    precision = 1.0 / prior_var
    for _ in range(_MAX_NEWTON):
        diff = theta[:, None] - theta[None, :]
        p = 1.0 / (1.0 + np.exp(-diff))  # p[i, j]: i beats j
        grad = (w - games * p).sum(axis=1) - precision * theta
        curvature = games * p * (1.0 - p)
        hessian = curvature - np.diag(curvature.sum(axis=1)) - precision * np.eye(k)
        step = np.linalg.solve(hessian, grad)
        theta = theta - step
        if np.max(np.abs(step)) < 1e-10:
            break
    diff = theta[:, None] - theta[None, :]
    p = 1.0 / (1.0 + np.exp(-diff))
    curvature = games * p * (1.0 - p)
    information = np.diag(curvature.sum(axis=1)) - curvature + precision * np.eye(k)
    # The covariance of the centred scores, without inverting the prior's weak hold on the
    # common level (1/precision along the all-ones direction, cancelled only in rounding):
    # adding J = 11'/k moves that eigenvalue from `precision` to `precision + 1`.
    ones = np.full((k, k), 1.0 / k)
    covariance = np.linalg.inv(information + ones) - ones / (precision + 1.0)
    centred = theta - theta.mean()
    se = np.sqrt(np.clip(np.diag(covariance), 0.0, None))
    order = sorted(range(k), key=lambda i: -centred[i])
    ranks = {i: r + 1 for r, i in enumerate(order)}
    return {
        name: Strength(
            score=float(centred[i]),
            ci95=(float(centred[i] - _Z95 * se[i]), float(centred[i] + _Z95 * se[i])),
            rank=ranks[i],
        )
        for name, i in index.items()
    }
