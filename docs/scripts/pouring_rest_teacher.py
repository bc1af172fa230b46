"""Record the paper's pouring set (bottles of four drinks, seed 0, as ``forcelfd teleop
--task pouring --seed 0``) with a teacher that holds the bottle upright for ``--rest-s``
seconds after each return and starts tilting before its first view arrives
(``PouringStrategy`` ``rest_s`` and ``start_before_view``; docs/learning.md, Pouring).

    python docs/scripts/pouring_rest_teacher.py OUT.mcap                  # rest 2 s, 12 drinks
    python docs/scripts/pouring_rest_teacher.py OUT.mcap --drinks 24      # six bottles
    python docs/scripts/pouring_rest_teacher.py OUT.mcap --wait-for-view  # the rest alone
"""

import argparse

from forcelfd.sim import TeachConfig, TeachSession
from forcelfd.tasks.pouring_teacher import PouringStrategy

p = argparse.ArgumentParser()
p.add_argument("out")
p.add_argument("--rest-s", type=float, default=2.0, help="upright rest after each return (default 2 s)")
p.add_argument("--drinks", type=int, default=12, help="drinks, four per bottle (default 12)")
p.add_argument("--wait-for-view", action="store_true", help="start only once the first view has arrived")
args = p.parse_args()
with TeachSession(TeachConfig(task="pouring", seed=0), args.out) as session:
    session.runner.teacher.strategy = PouringStrategy(rest_s=args.rest_s, start_before_view=not args.wait_for_view)
    res = session.record(args.drinks)
print(f"{res['demos']} demonstrations ({res['successes']} successful) -> {args.out}")
