"""Synthetic multimap cases, known truths for the multimap learners and GMRa (tests,
``experiments/multimap_offline.py``, ``docs/results.md`` "Multimap learners")."""

from __future__ import annotations

import numpy as np


def square_root(seed: int, n: int = 400, noise: float = 0.05):
    """Seed 000's Fig. 7 multimap: x ~ U(0, 4), y = s sqrt(x) + N(0, noise^2) with the sign s
    = +/-1 at random (sqrt(4) in {2, -2}), in random order, standardised as seed 000 requires.
    Returns X (n, 1), Y (n,), the branch s (n,) and the scalers (x mean, x std, y mean, y std)."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(0.0, 4.0, n)
    s = rng.choice([-1, 1], n)
    y = s * np.sqrt(x) + noise * rng.standard_normal(n)
    scale = (x.mean(), x.std(), y.mean(), y.std())
    return ((x - scale[0]) / scale[1])[:, None], (y - scale[2]) / scale[3], s, scale


def aliased_demos(rng, n_demos: int = 8, k: int = 40) -> list[np.ndarray]:
    """x rises 0 -> 1 with y = +1, visits (1, 2] with y = 0, then falls 1 -> 0 with y = -1:
    every x in [0, 1] is seen twice with opposite outputs (the paper's Fig. 8a in one
    dimension); only the past tells the two apart. ``n_demos`` arrays (3 k, 2) of [x, y]."""
    demos = []
    for _ in range(n_demos):
        x = np.r_[np.linspace(0, 1, k), np.linspace(1, 2, k // 2), np.linspace(2, 1, k // 2), np.linspace(1, 0, k)]
        y = np.r_[np.ones(k), np.zeros(k), -np.ones(k)]
        demos.append(np.column_stack([x + 0.02 * rng.standard_normal(x.size), y + 0.05 * rng.standard_normal(x.size)]))
    return demos
