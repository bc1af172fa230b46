"""The teaching profile of a session: who was in control, for how long (seed 001, Fig. 6).

A teaching session (``forcelfd teach``, :mod:`forcelfd.app.interactive`) records an event
``control`` at every change of source (teacher, default, a learner), ``demo_request``,
``confidence`` at every learning tick and ``refit`` between trials, and a metadata block
``teaching``.  :func:`teaching_profile` reads them back;
:func:`forcelfd.figures.plot_teaching_profile` draws teaching time over session time.  A trial starts with the
default in control (the source is reset with the arm at each trial's start).
"""

from __future__ import annotations

import numpy as np


def teaching_profile(reader) -> dict | None:
    """The teaching profile of a session (a :class:`forcelfd.session.SessionReader`): per
    source the seconds and fraction of the trials' time in control, the teacher's minutes,
    requests, hand-overs, takeovers, refits and each learner's mean confidence; ``timeline``:
    (session time s, cumulative teacher s) at every change (seed 001's Fig. 6).  None for a
    session without teaching."""
    meta = reader.metadata.get("teaching")
    if meta is None:
        return None
    names = ["teacher", "default"] + list(meta.get("learners", []))
    demos = [(d.labels, d.t_ns[0], d.t_ns[-1]) for d in reader.demos if len(d)]
    changes = sorted((e.t_ns, e.data.get("source")) for e in reader.events if e.kind == "control")
    seconds = dict.fromkeys(names, 0.0)
    timeline = [(0.0, 0.0)]
    taught = 0.0
    t_first = demos[0][1] if demos else 0
    for _, a, b in demos:
        who = "default"  # a trial starts with the default holding
        cuts = [(t, s) for t, s in changes if a <= t <= b]  # a change in the first cycle too
        t_prev = a
        for t, s in cuts + [(b, None)]:
            dt = float(t - t_prev) * 1e-9
            seconds[who] = seconds.get(who, 0.0) + dt
            if who == "teacher":
                taught += dt
            timeline.append((round(float(t - t_first) * 1e-9, 3), round(taught, 3)))
            t_prev = t
            if s is not None:
                who = s
    total = sum(seconds.values())
    conf = {n: [] for n in meta.get("learners", [])}
    for e in reader.events:
        if e.kind == "confidence":
            for n in conf:
                if e.data.get(n) is not None:
                    conf[n].append(e.data[n])
    kinds = [e.kind for e in reader.events]
    return {
        "learners": meta.get("learners", []),
        "trials": len(demos),
        "seconds": {k: round(v, 3) for k, v in seconds.items()},
        "fraction": {k: round(v / total, 4) if total else None for k, v in seconds.items()},
        "teacher_minutes": round(taught / 60.0, 3),
        "requests": kinds.count("demo_request"),
        "hand_overs": kinds.count("control"),
        "refits": kinds.count("refit"),
        "mean_confidence": {n: round(float(np.mean(v)), 4) if v else None for n, v in conf.items()},
        "timeline": timeline,
    }


__all__ = ["teaching_profile"]
