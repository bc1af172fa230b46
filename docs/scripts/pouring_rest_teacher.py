"""Record the paper's pouring set (bottles of four drinks, seed 0, as ``forcelfd teleop
--task pouring --seed 0``) with a teacher that holds the bottle upright for ``--rest-s``
seconds after each return and starts tilting before its first view arrives
(``PouringStrategy`` ``rest_s`` and ``start_before_view``; docs/learning.md, Pouring).

    python docs/scripts/pouring_rest_teacher.py OUT.mcap                  # rest 2 s, 12 drinks
    python docs/scripts/pouring_rest_teacher.py OUT.mcap --drinks 24      # six bottles
    python docs/scripts/pouring_rest_teacher.py OUT.mcap --wait-for-view  # the rest alone
    python docs/scripts/pouring_rest_teacher.py OUTDIR --per-bottle 6     # as forcelfd demo records

``--per-bottle N``: one session file per bottle in the folder OUTDIR, with the seeds
``forcelfd demo --task pouring`` (and ``forcelfd evaluate``) give their bottles
(``forcelfd.evaluate.record_pouring_set``); train and pour from them with
``forcelfd evaluate --experiments pouring --pouring-sessions OUTDIR/*.mcap``.
"""

import argparse

from forcelfd.tasks.pouring_teacher import PouringStrategy

p = argparse.ArgumentParser()
p.add_argument("out")
p.add_argument("--rest-s", type=float, default=2.0, help="upright rest after each return (default 2 s)")
p.add_argument("--drinks", type=int, default=12, help="drinks, four per bottle (default 12)")
p.add_argument("--wait-for-view", action="store_true", help="start only once the first view has arrived")
p.add_argument("--per-bottle", type=int, default=0, metavar="N", help="N bottles, a session file each, in folder OUT")
p.add_argument("--seed", type=int, default=0)
args = p.parse_args()
strategy = PouringStrategy(rest_s=args.rest_s, start_before_view=not args.wait_for_view)
if args.per_bottle:
    from forcelfd.evaluate import record_pouring_set

    files, drinks = record_pouring_set(args.out, args.per_bottle, args.seed, n_jobs=2, strategy=strategy)
    ok = [d for d in drinks if d.get("success")]
    print(f"{len(drinks)} demonstrations ({len(ok)} successful) -> {', '.join(map(str, files))}")
else:
    from forcelfd.sim import TeachConfig, TeachSession

    with TeachSession(TeachConfig(task="pouring", seed=args.seed), args.out) as session:
        session.runner.teacher.strategy = strategy
        res = session.record(args.drinks)
    print(f"{res['demos']} demonstrations ({res['successes']} successful) -> {args.out}")
