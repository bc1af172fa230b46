"""Plain BIC against BIC with an effective sample size, on a recorded ball-in-box set.

    forcelfd teleop --demos 40 --seed 0 --out /tmp/bib40.mcap       # about 3 min
    python experiments/bic_ess.py /tmp/bib40.mcap --states 2-20      # about 4 min on 2 cores

Trains as ``forcelfd train`` does (the paper's inputs: the wrench alone, MIFS-U with phi = 0.3;
the dataset's velocity targets, standardised joint data), once per wrench frame (``--frames``),
and prints for each: the inputs, every column's integrated autocorrelation time (ticks,
:func:`forcelfd.hmm.integrated_time`), tau, T and T_eff = T / tau, and per state count the
log-likelihood, the free parameters, ``-2 log L + p log T`` and ``-2 log L / tau + p log(T /
tau)``, with the count each criterion picks. Sokal's window constant ``c`` (5) sets tau; the
choices it would give with c = 3 and 8 are printed too, from the same fits. ``--json FILE``
writes all of it.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
from forcelfd.cli import script_errors


def measure(path: str, frame: str, states, jobs: int, seed: int) -> dict:
    from forcelfd.learn import TrainSettings, train
    from forcelfd.dataset import DatasetConfig, load_sessions
    from forcelfd.hmm import HMMConfig, information_criterion, integrated_time, sample_tau

    data = load_sessions([path], DatasetConfig(task="ball-in-box", wrench_frame=frame))
    t0 = time.perf_counter()
    result = train(data, TrainSettings(hmm=HMMConfig(n_jobs=jobs), states=tuple(states), seed=seed))
    bic = result.bic
    columns = result.mifs.selected_names + list(data.target_names)
    by_c = {}
    for c in (3.0, 5.0, 8.0):  # tau does not depend on the columns' scale: the joint data as they are
        tau_c = sample_tau(integrated_time(result.joint, data.lengths, c=c))
        crit = [information_criterion(f.log_likelihood, f.n_params, bic.n_samples, tau_c) for f in bic.fits]
        by_c[c] = {"tau": round(tau_c, 2), "choice": bic.states[int(np.argmin(crit))]}
    return {
        "frame": frame, "inputs": result.mifs.selected_names, "columns": columns,
        "demos": len(data.demos), "lengths": [int(data.lengths.min()), int(np.median(data.lengths)),
                                              int(data.lengths.max())],
        "tau_columns": dict(zip(columns, [round(float(t), 2) for t in bic.tau_columns])),
        "tau": round(bic.tau, 2), "T": bic.n_samples, "T_eff": round(bic.n_eff, 1),
        "states": bic.states, "log_likelihood": [round(v, 1) for v in bic.log_likelihood.tolist()],
        "n_params": bic.n_params, "bic": [round(v, 1) for v in bic.bic.tolist()],
        "bic_ess": [round(v, 1) for v in bic.bic_ess.tolist()], "choices": bic.choices,
        "by_window_c": by_c, "not_converged": bic.not_converged, "train_s": round(time.perf_counter() - t0, 1),
    }


def show(m: dict) -> None:
    print(f"== wrench frame {m['frame']}: inputs {', '.join(m['inputs'])}; {m['demos']} demonstrations, "
          f"{m['lengths'][0]}/{m['lengths'][1]}/{m['lengths'][2]} ticks (min/median/max)")
    print("   tau per column: " + ", ".join(f"{k} {v:g}" for k, v in m["tau_columns"].items()))
    print(f"   tau {m['tau']:g} ticks, T {m['T']}, T_eff {m['T_eff']:g}")
    print(f"   {'N':>3} {'log L':>10} {'p':>5} {'BIC':>10} {'BIC-ESS':>9}")
    for row in zip(m["states"], m["log_likelihood"], m["n_params"], m["bic"], m["bic_ess"]):
        print(f"   {row[0]:>3} {row[1]:>10.1f} {row[2]:>5} {row[3]:>10.1f} {row[4]:>9.1f}")
    print(f"   plain BIC chooses {m['choices']['bic']}, BIC-ESS chooses {m['choices']['bic-ess']}; "
          + "; ".join(f"c = {c:g}: tau {v['tau']:g}, chooses {v['choice']}" for c, v in m["by_window_c"].items()))
    if m["not_converged"]:
        print(f"   EM hit n_iter for {m['not_converged']} states")
    print(f"   trained in {m['train_s']:g} s")


def main(argv=None) -> int:
    from forcelfd.commands.train import parse_states

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("session", help="a ball-in-box session (.mcap)")
    p.add_argument("--states", default="2-20", help="state counts to sweep (default 2-20)")
    p.add_argument("--frames", default="sensor,base", help="wrench frames, comma-separated (default sensor,base)")
    p.add_argument("--jobs", type=int, default=2, help="parallel EM runs (default 2)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", default=None, metavar="FILE", help="also write the measurements as JSON")
    args = p.parse_args(argv)
    out = []
    for frame in args.frames.split(","):
        out.append(measure(args.session, frame.strip(), parse_states(args.states), args.jobs, args.seed))
        show(out[-1])
        sys.stdout.flush()
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    with script_errors("bic_ess"):
        raise SystemExit(main())
