"""Record the default pouring set with bottles that do not all start at the same fill
(docs/learning.md, "The policy's overpours, traced"): does a trained level lose its own
HMM states, and pour like an interpolated one?

    python docs/scripts/pouring_varied_fill.py OUT.mcap [--fills 500,487,473] [--seed 0]

The same as ``forcelfd teleop --task pouring --seed SEED --out OUT.mcap`` (three bottles of
four drinks, the same teacher and bottle seeds) except that bottle k starts with the k-th of
``--fills`` ml (the bottle holds whole particles of 6.7 ml, so 487 and 473 ml are two and
four particles short of full). It wraps ``forcelfd.sim.PouringRunner.start`` for the
recording (an experiment, not an option). Train and replay it as docs/learning.md does.
"""

import argparse
import json
from pathlib import Path

from forcelfd.sim import PouringRunner, TeachConfig, TeachSession

if __name__ == "__main__":
    a = argparse.ArgumentParser()
    a.add_argument("out")
    a.add_argument("--fills", default="500,487,473")
    a.add_argument("--seed", type=int, default=0)
    args = a.parse_args()
    fills = [float(v) for v in args.fills.split(",")]
    start = PouringRunner.start

    def start_filled(self, labels):
        if labels["fill_level"] != 0:
            return start(self, labels)
        # a new bottle: the runner's one reset fills it to the bottle's own level (same packing seed)
        reset, fill = self.task.reset, fills[(labels["bottle"] - 1) % len(fills)]
        self.task.reset = lambda seed=None: reset(fill_ml=fill, seed=seed)
        try:
            start(self, labels)
        finally:
            del self.task.reset

    PouringRunner.start = start_filled
    with TeachSession(TeachConfig(task="pouring", seed=args.seed), Path(args.out)) as s:
        summary = s.record(12)
    print(json.dumps({"fills": [r["fill_ml"] for r in s.results], "poured": [r["poured_ml"] for r in s.results],
                      "successes": summary["successes"]}))
