"""Record the paper's pouring set (three bottles of four drinks, seed 0, as ``forcelfd teleop
--task pouring --seed 0``) with a teacher that holds the bottle upright for REST_S seconds
after each return and starts tilting before its first view arrives (``PouringStrategy``
``rest_s`` and ``start_before_view``; docs/learning.md, Pouring).

    python docs/scripts/pouring_rest_teacher.py OUT.mcap [REST_S]      # default 2 s
"""

import sys
from pathlib import Path

from forcelfd.sim import TeachConfig, TeachSession
from forcelfd.tasks.pouring_teacher import PouringStrategy

out, rest_s = Path(sys.argv[1]), float(sys.argv[2]) if len(sys.argv) > 2 else 2.0
with TeachSession(TeachConfig(task="pouring", seed=0), out) as session:
    session.runner.teacher.strategy = PouringStrategy(rest_s=rest_s, start_before_view=True)
    res = session.record(12)
print(f"{res['demos']} demonstrations ({res['successes']} successful) -> {out}")
