"""``forcelfd inspect FILE``: what a session file or a policy file holds.

A session (``.mcap``): demonstrations (labels, durations, records), rates, dropped and skipped
cycles, stale device counts, supervisor events and a metadata summary.  A truncated file (a
recording that was killed) is read up to its last complete chunk with a warning on stderr.

A policy (``forcelfd train``'s ``.json``): task, regression and rate, the inputs and outputs,
the model's size and how it was chosen (BIC-ESS against plain BIC, tau), MIFS-U's steps, the
sessions it was trained on (names and SHA-256) and the library versions, so two policies can
be told apart without reading their JSON.
"""

from __future__ import annotations

import os
import stat
import sys
import warnings

import numpy as np

HELP = "print what a session file holds"


def add_arguments(p) -> None:
    p.add_argument("session", metavar="FILE",
                   help="an .mcap session file written by forcelfd teleop, or a policy .json written by forcelfd train")
    p.add_argument("--states", action="store_true",
                   help="a policy: also each HMM state, its inputs' and outputs' means in their units, "
                        "how likely it stays and where it goes (with --json: always given)")


def run(args) -> int:
    from ..cli import print_json
    from ..session import SessionReader, SessionTruncatedWarning

    check_regular_file(args.session)
    if args.session.lower().endswith(".json"):
        from ..policy import Policy

        info = policy_summary(Policy.load(args.session), args.session)
        if args.json:
            print_json(info)
        else:
            _print_policy(info, states=args.states)
        return 0
    if args.states:
        from ..errors import ConfigError

        raise ConfigError("--states is for a policy file (.json); a session has no model")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SessionTruncatedWarning)
        reader = SessionReader(args.session)
    for w in reader.warnings:
        print(f"forcelfd inspect: warning: {w}", file=sys.stderr)
    info = summarize(reader)
    if args.json:
        print_json(info)
    else:
        _print(info)
    return 0


_KINDS = ((stat.S_ISFIFO, "a FIFO"), (stat.S_ISDIR, "a directory"), (stat.S_ISCHR, "a character device"),
          (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))


def check_regular_file(path) -> None:
    """SessionError (one line) when ``path`` exists and is not a regular file: opening a FIFO
    for reading waits for a writer forever, a device reads without end.  A missing file is left
    to the reader, which says so."""
    from ..errors import SessionError

    try:
        mode = os.stat(path).st_mode
    except OSError:
        return
    if not stat.S_ISREG(mode):
        kind = next((name for test, name in _KINDS if test(mode)), "not a regular file")
        raise SessionError(f"{path} is {kind}, not a session file; give an .mcap file written by forcelfd teleop")


def summarize(reader) -> dict:
    """The inspect figures of a :class:`forcelfd.session.SessionReader` as a dict."""
    rec = reader.records
    n = len(rec)
    span_s = float(rec["t_ns"][-1] - rec["t_ns"][0]) / 1e9 if n > 1 else 0.0
    skipped = int(rec["skipped"].sum()) if "skipped" in rec.dtype.names else 0
    cycles = rec["cycle"] if n else np.zeros(0, np.int64)
    # cycle numbers that never reached the file: skipped periods plus records the queue dropped
    gaps = int((cycles[-1] - cycles[0] + 1) - n) if n else 0
    summary = reader.summary
    info = {
        "path": str(reader.path),
        "format": reader.version,
        "truncated": reader.truncated,
        "records": n,
        "duration_s": round(span_s, 3),
        "rate_hz": round((n - 1) / span_s, 1) if span_s > 0 else None,
        "missing_cycles": gaps,
        "skipped_periods": skipped,
        "dropped_by_writer": summary.get("dropped"),
        "ft_stale": int(rec["ft_stale"].sum()) if n else 0,
        "haptic_stale": int(rec["haptic_stale"].sum()) if n else 0,
        "lateness_us": _pct(rec["lateness_ns"]) if n else {},
        "compute_us": _pct(rec["t_compute_ns"]) if n else {},
        # the haptic channel (end of the read to the force sent); files before the field: {}
        "force_path_us": _pct(rec["t_force_ns"]) if n and "t_force_ns" in rec.dtype.names else {},
        # which teleop step the loop ran ("python" / "compiled"); files before the field: None
        "teleop_step": reader.metadata.get("teleop", {}).get("ik"),
        "demos": [_demo(d) for d in reader.demos],
        "supervisor_events": _supervisor(reader.supervisor_events),
        "events": len(reader.events),
        "metadata": {name: sorted(values) for name, values in reader.metadata.items()},
    }
    task = reader.metadata.get("task", {})
    if task:
        info["task"] = task.get("name", task.get("task"))
    from ..teaching import teaching_profile

    profile = teaching_profile(reader)  # a teaching session (forcelfd teach); None otherwise
    if profile is not None:
        info["teaching"] = profile
    return info


def _pct(a) -> dict:
    a = np.asarray(a, dtype=float) / 1e3
    return {"p50": round(float(np.percentile(a, 50)), 1), "p99": round(float(np.percentile(a, 99)), 1),
            "max": round(float(a.max()), 1)}


def _demo(d) -> dict:
    return {"index": d.index, "records": len(d), "duration_s": round(d.duration_s, 3), "complete": d.complete,
            "labels": d.labels}


def _supervisor(events) -> dict:
    by_reason: dict[str, int] = {}
    stops = []
    for e in events:
        if e.data.get("state") == "fault":
            for r in e.data.get("reasons", []):
                by_reason[r] = by_reason.get(r, 0) + 1
        elif e.data.get("state") == "stopped":
            stops.append(e.data.get("reason", "stop"))
    return {"count": len(events), "faults_by_reason": by_reason, "stopped_by": stops}


def _print(info: dict) -> None:
    print(f"session   {info['path']}  (format {info['format']}{', TRUNCATED' if info['truncated'] else ''})")
    if info.get("task"):
        print(f"task      {info['task']}")
    rate = f"{info['rate_hz']} Hz" if info["rate_hz"] else "-"
    print(f"records   {info['records']} over {info['duration_s']} s ({rate})")
    print(f"cycles    missing {info['missing_cycles']}, skipped periods {info['skipped_periods']}, "
          f"dropped by writer {info['dropped_by_writer'] if info['dropped_by_writer'] is not None else 'unknown'}")
    print(f"stale     F/T {info['ft_stale']}, haptic {info['haptic_stale']}")
    if info["lateness_us"]:
        lat, cmp_ = info["lateness_us"], info["compute_us"]
        print(f"timing    lateness p50/p99/max {lat['p50']}/{lat['p99']}/{lat['max']} us, "
              f"compute p50/p99/max {cmp_['p50']}/{cmp_['p99']}/{cmp_['max']} us")
        fp = info["force_path_us"]
        if fp and fp["max"] > 0:  # the simulated clock's stage times are all zero: one line is enough
            step = f", teleop step {info['teleop_step']}" if info["teleop_step"] else ""
            print(f"          force path (read to force sent) p50/p99/max {fp['p50']}/{fp['p99']}/{fp['max']} us{step}")
    sup = info["supervisor_events"]
    faults = ", ".join(f"{k} {v}" for k, v in sup["faults_by_reason"].items()) or "none"
    stops = f"; stopped by {', '.join(sup['stopped_by'])}" if sup["stopped_by"] else ""
    print(f"safety    {sup['count']} supervisor events; faults: {faults}{stops}")
    print(f"demos     {len(info['demos'])}")
    for d in info["demos"]:
        labels = " ".join(f"{k}={v}" for k, v in d["labels"].items())
        flag = "" if d["complete"] else "  (incomplete)"
        print(f"  #{d['index']:<3} {d['duration_s']:8.3f} s {d['records']:7d} records  {labels}{flag}")
    if info.get("teaching"):
        from .teach import print_profile

        print_profile(info["teaching"])
    print("metadata  " + "; ".join(f"{k}: {', '.join(v)}" for k, v in info["metadata"].items()))


def policy_summary(policy, path) -> dict:
    """The inspect figures of a loaded :class:`forcelfd.policy.Policy` as a dict."""
    t = policy.training or {}
    bic = t.get("bic") or {}
    feats = policy.features or {}
    return {
        "path": str(path), "task": policy.task, "regression": policy.regression, "rate_hz": policy.rate_hz,
        "inputs": [{"name": n, "source": src} for n, src in zip(policy.input_names, policy.input_sources)],
        "outputs": list(policy.output_names), "output_signal": policy.output_signal,
        "states": int(policy.means.shape[0]), "transition_floor": policy.transition_floor,
        "experts": None if policy.experts is None else (policy.experts.get("kind") or policy.regression),
        "state_choice": {"criterion": bic.get("criterion"), "swept": bic.get("states"), "chose": bic.get("best"),
                         "choices": bic.get("choices"), "tau_ticks": bic.get("tau"), "n_eff": bic.get("n_eff"),
                         "runner_up": _runner_up(bic)},
        "mifs": {"selected": feats.get("selected_names"), "zeta": feats.get("zeta"),
                 "stop_reason": feats.get("stop_reason"), "config": feats.get("config")},
        "demos": t.get("n_demos"), "samples": t.get("n_samples"), "skipped": t.get("skipped", []),
        "fit_rmse": t.get("fit_rmse"), "sessions": policy.sessions, "versions": policy.versions,
        "hmm_states": state_table(policy),
    }


#: a transition below this per tick is left out of a state's exits
EXIT_MIN = 1e-3


def state_table(policy) -> list[dict]:
    """Each HMM state of ``policy``: its inputs' and outputs' means in their own units (the
    policy's standardisation undone; a policy with an output offset learns increments over its
    inputs, named ``q1_step``), the probability it stays a tick and the states it moves to with
    at least :data:`EXIT_MIN` a tick."""
    from ..dataset import step_names

    dx = len(policy.input_names)
    outputs = step_names(policy.output_names) if policy.output_offset is not None else list(policy.output_names)
    scale = np.concatenate([policy.input_scale, policy.output_scale])
    mean = np.concatenate([policy.input_mean, policy.output_mean])
    means = policy.means * scale + mean
    A = policy.transmat
    return [{"state": k, "stay": float(A[k, k]),
             "exits": {str(j): float(A[k, j]) for j in range(len(A)) if j != k and A[k, j] >= EXIT_MIN},
             "inputs": dict(zip(policy.input_names, map(float, means[k, :dx]))),
             "outputs": dict(zip(outputs, map(float, means[k, dx:])))}
            for k in range(len(A))]


def _runner_up(bic: dict) -> dict | None:
    """The criterion's second choice and its margin (policies before the field: from the sweep)."""
    if "runner_up" in bic:
        return bic["runner_up"]
    values = bic.get("bic_ess" if bic.get("criterion") == "bic-ess" else "bic")
    if not bic.get("states") or not values:
        return None
    from ..hmm import runner_up

    return runner_up(bic["states"], values)


def _print_policy(info: dict, states: bool = False) -> None:
    print(f"{info['path']}: a {info['task']} policy, {info['regression']} at {info['rate_hz']:g} Hz")
    ins = ", ".join(f"{i['name']} ({i['source'][0]}[{i['source'][1]}])" for i in info["inputs"])
    print(f"  inputs: {ins}")
    print(f"  outputs: {', '.join(info['outputs'])} ({info['output_signal']})")
    c = info["state_choice"]
    how = ""
    if c["chose"] is not None:
        swept = c["swept"] or []
        span = f"{min(swept)}-{max(swept)}" if swept else "?"
        how = f", {c['criterion']} chose {c['chose']} from {span}"
        if c.get("runner_up"):
            how += f" (next {c['runner_up']['states']} by {c['runner_up']['margin']:g})"
        if c.get("choices"):
            how += " (" + ", ".join(f"{k}: {v}" for k, v in c["choices"].items()) + ")"
        if c.get("tau_ticks"):
            how += f"; tau {c['tau_ticks']:.1f} ticks, T/tau {c['n_eff']:.0f}"
    print(f"  model: {info['states']} states{how}" + (f"; experts {info['experts']}" if info["experts"] else "")
          + (f"; transition floor {info['transition_floor']:g}" if info["transition_floor"] else ""))
    m = info["mifs"]
    if m["selected"]:
        zeta = ", ".join(f"{z:.4f}" for z in (m["zeta"] or []))
        print(f"  MIFS-U: {', '.join(m['selected'])} (zeta per step: {zeta}; {m['stop_reason'] or 'k reached'})")
    print(f"  trained on {info['demos']} demonstrations, {info['samples']} samples"
          + (f" ({len(info['skipped'])} left out)" if info["skipped"] else ""))
    for sess in info["sessions"]:
        print(f"    {sess.get('file')}: {sess.get('demos')} demonstrations, sha256 {str(sess.get('sha256'))[:16]}...")
    if info["versions"]:
        print("  versions: " + ", ".join(f"{k} {v}" for k, v in info["versions"].items()))
    if states:
        print(f"  states (means in their units; exits of at least {EXIT_MIN:g} a tick):")
        for st in info["hmm_states"]:
            ins = " ".join(f"{n} {v:+.4g}" for n, v in st["inputs"].items())
            outs = " ".join(f"{n} {v:+.4g}" for n, v in st["outputs"].items())
            exits = ", ".join(f"{j}: {v:.4f}" for j, v in st["exits"].items()) or "none"
            print(f"    {st['state']}: stay {st['stay']:.4f}, exits {exits}; in {ins}; out {outs}")
