"""MIFS-U input selection adapted to several outputs (paper section 3, Algorithm 1, eq. 5 and 6).

Relevance of input ``x_i`` is its mean MI over the outputs, ``I(Y, x_i) = mean_j I(y_j, x_i)``
(Algorithm 1, step 3). The first input is the most relevant one; each later one maximises the
conditional MI approximated as in Kwak & Choi (2002), eq. 5 of the paper::

    I(Y, x_i | S) = I(Y, x_i) - beta * sum_{s in S} I(Y, x_s) / H(x_s) * I(x_s, x_i)

Reading of Algorithm 1's ``x_s``: the paper writes one ``x_s`` ("the" selected input) while
Kwak & Choi sum the penalty over *all* already selected inputs. We follow Kwak & Choi by default
(``conditioning="all"``): with only the last input in the penalty, an input redundant with the
first choice is no longer penalised from the third step on and can be picked again. The literal
reading is available as ``conditioning="last"``. Because eq. 5 is linear in the MI values, the
mean over outputs of the per-output conditional MI equals the formula applied to the mean MI;
both are recorded (the per-output values are the paper's Figs. 5 b, c and 6 b, c).

Stopping (eq. 6): with ``phi`` the candidate ``x_c`` of step t is taken only while
``zeta_t = I(Y, x_c | S) / I(Y, Omega_t) >= phi``, where ``I(Y, Omega_t)`` is the sum of the
conditional MI each selected input had when it was chosen (the first one's plain relevance).
With ``k`` exactly k inputs are taken; with both, ``k`` caps the phi rule.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import ConfigError, DataError
from .mi import DEFAULT_BINS, DEFAULT_STRATEGY, STRATEGIES, bin_edges, check_samples, entropy, mutual_information


@dataclass(frozen=True)
class MIFSConfig:
    """``k``: number of inputs to keep; ``phi``: zeta threshold in (0, 1] (paper: 0.3);
    at least one of them. ``bins``: histogram rule or count (see ``forcelfd.mi``).
    ``beta``: weight of the redundancy penalty (Kwak & Choi's beta, 1 in the paper).
    ``conditioning``: ``"all"`` selected inputs in the penalty (Kwak & Choi) or the ``"last"`` one.
    ``strategy``: bin placement, ``"quantile"`` or ``"width"``.
    """

    k: int | None = None
    phi: float | None = None
    bins: int | str = DEFAULT_BINS
    strategy: str = DEFAULT_STRATEGY
    beta: float = 1.0
    conditioning: str = "all"

    def __post_init__(self):
        if self.k is None and self.phi is None:
            raise ConfigError("MIFS-U needs k (number of inputs) or phi (zeta threshold, e.g. 0.3)")
        if self.k is not None and (not isinstance(self.k, (int, np.integer)) or self.k < 1):
            raise ConfigError(f"k must be a positive integer, got {self.k!r}")
        if self.phi is not None and not (0.0 < self.phi <= 1.0):
            raise ConfigError(f"phi must be in (0, 1], got {self.phi!r}")
        if not (self.beta >= 0.0):
            raise ConfigError(f"beta must be >= 0, got {self.beta!r}")
        if self.strategy not in STRATEGIES:
            raise ConfigError(f"strategy must be one of {', '.join(STRATEGIES)}, got {self.strategy!r}")
        if self.conditioning not in ("all", "last"):
            raise ConfigError(f"conditioning must be 'all' or 'last', got {self.conditioning!r}")


@dataclass
class MIFSStep:
    """One selection phase. ``cond_mi``: (n_in,) mean conditional MI of every input (NaN for
    inputs already selected; plain relevance at step 0). ``cond_mi_per_output``: (n_in, n_out).
    ``candidate``: index of the best remaining input; ``zeta``: its eq. 6 ratio (None at step 0);
    ``taken``: whether it was selected."""

    step: int
    cond_mi: np.ndarray
    cond_mi_per_output: np.ndarray
    candidate: int
    zeta: float | None
    taken: bool


@dataclass
class MIFSResult:
    """``mi``: (n_in, n_out) I(x_i, y_j); ``relevance``: (n_in,) mean over outputs;
    ``redundancy``: (n_in, n_in) I(x_i, x_j); ``entropy``: (n_in,) H(x_i) on the same bins;
    ``selected``: input indices in selection order; ``steps``: every phase; all in nats."""

    input_names: list[str]
    output_names: list[str]
    mi: np.ndarray
    relevance: np.ndarray
    redundancy: np.ndarray
    entropy: np.ndarray
    selected: list[int]
    steps: list[MIFSStep]
    stop_reason: str
    config: MIFSConfig
    zeta: list[float] = field(default_factory=list)

    @property
    def selected_names(self) -> list[str]:
        return [self.input_names[i] for i in self.selected]

    def to_dict(self) -> dict:
        """JSON-ready summary (used by the policy file and the report)."""
        return {
            "input_names": self.input_names,
            "output_names": self.output_names,
            "selected": list(map(int, self.selected)),
            "selected_names": self.selected_names,
            "mi": self.mi.tolist(),
            "relevance": self.relevance.tolist(),
            "zeta": [float(z) for z in self.zeta],
            "stop_reason": self.stop_reason,
            "steps": [{"step": s.step, "cond_mi": _nan_to_none(s.cond_mi), "candidate": int(s.candidate),
                       "zeta": s.zeta, "taken": s.taken} for s in self.steps],
            "config": {"k": self.config.k, "phi": self.config.phi, "bins": self.config.bins,
                       "strategy": self.config.strategy,
                       "beta": self.config.beta, "conditioning": self.config.conditioning},
        }


def select_inputs(X: np.ndarray, Y: np.ndarray, config: MIFSConfig,
                  input_names: list[str] | None = None,
                  output_names: list[str] | None = None) -> MIFSResult:
    """Run MIFS-U. ``X``: (T, n_in) inputs, ``Y``: (T, n_out) outputs, rows paired."""
    X = check_samples(X, "X")
    Y = check_samples(Y, "Y")
    if X.shape[0] != Y.shape[0]:
        raise DataError(f"X and Y must have the same number of rows, got {X.shape[0]} and {Y.shape[0]}")
    n_in = X.shape[1]
    in_names = _names(input_names, n_in, "x")
    out_names = _names(output_names, Y.shape[1], "y")

    ex = [bin_edges(c, config.bins, config.strategy) for c in X.T]
    ey = [bin_edges(c, config.bins, config.strategy) for c in Y.T]
    mi = np.array([[mutual_information(xi, yj, edges_x=ex[i], edges_y=ey[j])
                    for j, yj in enumerate(Y.T)] for i, xi in enumerate(X.T)])
    red = np.zeros((n_in, n_in))
    for i in range(n_in):
        for j in range(i + 1, n_in):
            red[i, j] = red[j, i] = mutual_information(X[:, i], X[:, j], edges_x=ex[i], edges_y=ex[j])
    h = np.array([entropy(c, edges=ex[i]) for i, c in enumerate(X.T)])
    selected, steps, stop, zetas = select_from_mi(mi, red, h, config)
    return MIFSResult(in_names, out_names, mi, mi.mean(axis=1), red, h, selected, steps, stop, config, zetas)


def select_from_mi(mi: np.ndarray, red: np.ndarray, h: np.ndarray, config: MIFSConfig):
    """Algorithm 1 on given information: ``mi`` (n_in, n_out) I(x_i, y_j), ``red`` (n_in, n_in)
    I(x_i, x_j), ``h`` (n_in,) H(x_i), all in nats (:func:`select_inputs` computes them from
    the histograms; a diagnostic may hand in corrected ones).  Returns (selected indices in
    order, the :class:`MIFSStep` of every phase, the stop reason, zeta per step)."""
    n_in = mi.shape[0]
    rel = mi.mean(axis=1)
    # A constant input has H = 0 and I = 0: its penalty ratio is 0, not 0/0.
    ratio = np.divide(mi, h[:, None], out=np.zeros_like(mi), where=h[:, None] > 0)
    k_max = n_in if config.k is None else min(config.k, n_in)

    first = int(np.argmax(rel))
    steps = [MIFSStep(0, rel.copy(), mi.copy(), first, None, True)]
    selected, zetas = [first], []
    accumulated = rel[first]
    stop = "no inputs left" if n_in == 1 else ""
    while not stop:
        if len(selected) >= k_max:
            stop = "k reached" if config.k is not None and k_max == config.k else "no inputs left"
            break
        cond_out = _conditional_mi(mi, ratio, red, selected, config)
        cond = cond_out.mean(axis=1)
        cond[selected] = np.nan
        cond_out[selected] = np.nan
        cand = int(np.nanargmax(cond))
        # nothing informative selected yet (all relevances 0): no candidate can add a share
        zeta = float(cond[cand] / accumulated) if accumulated > 0 else 0.0
        take = config.phi is None or zeta >= config.phi
        steps.append(MIFSStep(len(steps), cond, cond_out, cand, zeta, take))
        zetas.append(zeta)
        if not take:
            stop = f"zeta {zeta:.3f} < phi {config.phi}"
            break
        selected.append(cand)
        accumulated += cond[cand]
    return selected, steps, stop, zetas


def _conditional_mi(mi, ratio, red, selected, config) -> np.ndarray:
    """Eq. 5 per output: (n_in, n_out)."""
    cond_set = selected if config.conditioning == "all" else selected[-1:]
    penalty = np.zeros_like(mi)
    for s in cond_set:
        # I(y_j, x_s) / H(x_s) * I(x_s, x_i) for every input i and output j
        penalty += red[s][:, None] * ratio[s][None, :]
    return mi - config.beta * penalty


def _names(names, n, prefix) -> list[str]:
    if names is None:
        return [f"{prefix}{i}" for i in range(n)]
    names = list(names)
    if len(names) != n:
        raise DataError(f"got {len(names)} names for {n} columns")
    return names


def _nan_to_none(a: np.ndarray) -> list:
    return [None if not np.isfinite(v) else float(v) for v in a]
