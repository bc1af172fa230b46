"""Statistics of trial results: summaries, success intervals, tests and trajectory errors.

A trial result is a dict with at least ``success`` (bool) and, when it succeeded, ``time_s``;
results of a run also carry ``experiment`` and ``controller`` (:func:`forcelfd.app.replay.run_trial`).
A trial runs to one time limit (the "eventual" one of ``forcelfd evaluate``); a stricter limit
is scored from the same trials: a success within ``limit_s`` is a success whose ``time_s`` is
at most ``limit_s`` (:func:`within`), so nothing runs twice.
"""

from __future__ import annotations

import numpy as np

from .errors import ConfigError


def within(r: dict, limit_s: float | None = None) -> bool:
    """``r`` succeeded, and when ``limit_s`` is given, by ``limit_s`` seconds (``time_s``)."""
    return bool(r["success"]) and (limit_s is None or (r.get("time_s") is not None and r["time_s"] <= limit_s))


def _scores(rs: list[dict], limit_s: float | None, prefix: str = "") -> dict:
    """Successes (``k``), ``success`` rate, exact 95 % interval (``ci95``) and, of the successful
    trials, ``mean_s``, ``std_s`` (sample std) and ``median_s``; keys after ``prefix``."""
    ok = [r for r in rs if within(r, limit_s)]
    t = np.array([r["time_s"] for r in ok], dtype=float)
    return {f"{prefix}{k}": v for k, v in {
        "k": len(ok), "success": len(ok) / len(rs), "ci95": interval(len(ok), len(rs)),
        "mean_s": float(t.mean()) if len(t) else None,
        "std_s": float(t.std(ddof=1)) if len(t) > 1 else None,
        "median_s": float(np.median(t)) if len(t) else None}.items()}


def summarize(results: list[dict], keys=("controller", "start"), strict_s: float | None = None) -> list[dict]:
    """Rows per distinct ``keys``: trials ``n``, ``held`` trials and the scores of the
    successful ones (:func:`_scores`: ``k``, ``success``, ``ci95``, ``mean_s``, ``std_s``,
    ``median_s``).  With ``strict_s``: the same again for the successes within ``strict_s``
    seconds, prefixed ``strict_`` (and ``strict_s`` itself)."""
    groups: dict[tuple, list] = {}
    for r in results:
        groups.setdefault(tuple(r[k] for k in keys), []).append(r)
    rows = []
    for key, rs in groups.items():
        row = dict(zip(keys, key)) | {"n": len(rs), "held": sum(r.get("outcome") == "held" for r in rs)}
        row |= _scores(rs, None)
        if strict_s is not None:
            row |= {"strict_s": strict_s} | _scores(rs, strict_s, "strict_")
        rows.append(row)
    return rows


def trials_of(res: dict, experiment: str, controller: str) -> list[dict]:
    """The trials of ``res["trials"]`` from ``experiment`` run by ``controller``."""
    return [r for r in res["trials"] if r["experiment"] == experiment and r["controller"] == controller]


def successes(rows, limit_s: float | None = None) -> int:
    """The successful trials of ``rows`` (within ``limit_s`` when given: :func:`within`)."""
    return sum(within(r, limit_s) for r in rows)


def rate(rows, limit_s: float | None = None) -> float | None:
    """The success rate of ``rows`` (within ``limit_s`` when given); None without trials."""
    return successes(rows, limit_s) / len(rows) if rows else None


def success_interval(k: int, n: int, level: float = 0.95) -> tuple[float, float] | None:
    """The exact (Clopper-Pearson) ``level`` confidence interval of a success rate of ``k`` in
    ``n`` trials, as (low, high); None without trials.  A target such as ">= 95 %" is ruled out
    by a run only when ``high`` is below it, and shown only when ``low`` is above it."""
    from scipy.stats import binomtest

    if n <= 0:
        return None
    if not 0 <= k <= n:
        raise ConfigError(f"a success count must be in 0..{n}, got {k}")
    ci = binomtest(int(k), int(n)).proportion_ci(confidence_level=level, method="exact")
    return float(ci.low), float(ci.high)


def interval(k: int, n: int) -> list | None:
    """:func:`success_interval` of ``k`` successes in ``n`` trials, rounded, for the tables."""
    ci = success_interval(k, n)
    return None if ci is None else [round(ci[0], 3), round(ci[1], 3)]


def greater_p_value(k_a: int, n_a: int, k_b: int, n_b: int) -> float:
    """One-sided Fisher exact p-value of "a succeeds more often than b" (``k`` of ``n`` each)."""
    from scipy.stats import fisher_exact

    return float(fisher_exact([[k_a, n_a - k_a], [k_b, n_b - k_b]], alternative="greater").pvalue)


def median_ratio(pairs) -> float | None:
    """median(a) / median(b) over ``(a, b)`` pairs; None without pairs."""
    return float(np.median([a for a, _ in pairs]) / np.median([b for _, b in pairs])) if pairs else None


def trajectory_rmse(a, b) -> np.ndarray | float:
    """Root-mean-square difference of two trajectories sampled on one clock from the same
    instant (row t of each is the same time), over their common duration (the shorter's rows):
    (T_a[, D]) and (T_b[, D]) -> (D,) or a float.  Plain time alignment, no warping: a
    trajectory that is late differs by its lateness."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    n = min(len(a), len(b))
    if n == 0:
        raise ConfigError("a trajectory RMSE needs two non-empty trajectories")
    err = np.sqrt(np.mean((a[:n] - b[:n]) ** 2, axis=0))
    return float(err) if err.ndim == 0 else err


def paired_outcomes(a, b) -> tuple[np.ndarray, np.ndarray]:
    """Two (n,) bool arrays of outcomes paired by trial (the same start and seed), checked."""
    a, b = np.asarray(a, dtype=bool), np.asarray(b, dtype=bool)
    if a.ndim != 1 or a.shape != b.shape or len(a) == 0:
        raise ConfigError(f"paired outcomes need two equally long non-empty lists, got {a.shape} and {b.shape}")
    return a, b


def mcnemar_exact(a, b) -> dict:
    """Exact McNemar test of paired outcomes ``a`` and ``b`` (n,) bool: the trials only ``a``
    succeeded in (``only_a``) against those only ``b`` did (``only_b``), a binomial test of
    ``only_a`` in ``only_a + only_b`` at 1/2 (scipy).  ``p_two_sided`` and ``p_a_greater``
    (one-sided: ``a`` succeeds more often); both 1.0 without discordant pairs."""
    from scipy.stats import binomtest

    a, b = paired_outcomes(a, b)
    only_a, only_b = int(np.sum(a & ~b)), int(np.sum(~a & b))
    if only_a + only_b == 0:
        return {"only_a": 0, "only_b": 0, "p_two_sided": 1.0, "p_a_greater": 1.0}
    return {"only_a": only_a, "only_b": only_b,
            "p_two_sided": float(binomtest(only_a, only_a + only_b).pvalue),
            "p_a_greater": float(binomtest(only_a, only_a + only_b, alternative="greater").pvalue)}


def paired_ratio(a, b, level: float = 0.95, seed: int = 0, n_resamples: int = 9999) -> dict:
    """The ratio of success rates ``mean(a) / mean(b)`` of paired outcomes (n,) bool and its
    ``level`` interval by the BCa bootstrap over trials, resampled in pairs (scipy's
    ``bootstrap(paired=True)``, ``seed``; the percentile interval where BCa is undefined, a
    degenerate sample of a few trials: ``method`` says which): ``ratio``, ``ci`` [low, high],
    ``k_a``, ``k_b``, ``n``.
    Raises ConfigError when ``b`` has no success (no ratio)."""
    from scipy.stats import bootstrap

    a, b = paired_outcomes(a, b)
    if not b.any():
        raise ConfigError("the ratio of success rates needs at least one success in the reference")
    fa, fb = a.astype(float), b.astype(float)

    def ratio(x, y, axis=-1):
        den = np.mean(y, axis=axis)
        return np.mean(x, axis=axis) / np.where(den > 0, den, np.nan)

    import warnings

    for method in ("BCa", "percentile"):  # BCa is undefined on degenerate samples (a few trials)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ci = bootstrap((fa, fb), ratio, paired=True, vectorized=True, confidence_level=level, method=method,
                           n_resamples=n_resamples, rng=np.random.default_rng(seed)).confidence_interval
        if np.isfinite(ci.low) and np.isfinite(ci.high):
            break
    return {"ratio": float(fa.mean() / fb.mean()), "ci": [float(ci.low), float(ci.high)], "method": method,
            "level": level, "k_a": int(a.sum()), "k_b": int(b.sum()), "n": len(a)}
