"""How predictable a dataset's futures are: the part of ``sim stats`` that looks at the 6 s to come.

For every agent a model is scored on (the focal track and the scored tracks, av2 categories 3 and
2) that is observed at the current step and has all 60 future steps, from the scene graph the
model itself reads (:func:`~ffinet_pyg.data.dataset.process_scene`, agent frame: x along the
agent's heading, origin at its current position):

* ``speed``: current speed, m/s, over the last 0.5 s of history (``|p^T - p^{T-5}| / 0.5 s``);
* ``end_speed``: speed over the last 0.5 s of the future;
* ``accel``: the largest longitudinal acceleration magnitude in the future, m/s^2: the change of
  the 0.5 s chord speed over 0.5 s (chords smooth the tracker's noise, which steps do not);
* ``yaw_rate``: the mean turning rate over the future, rad/s: the change of the 0.5 s chord's
  direction over 0.5 s, where both chords move faster than 2 m/s (a standing track's jitter has
  no direction);
* ``turn``: the course change over the future, degrees: the last moving chord's direction in the
  agent frame (0 for an agent that never moves faster than 2 m/s);
* ``stop_and_go``: the chord speed falls below 0.5 m/s and exceeds 3 m/s within the 11 s window
  (the observed 5 s and the future 6 s; the future and the observed tail where history has gaps);
* ``cv_fde`` / ``lf_fde``: constant velocity's and lane following's displacement at 6 s, m, from
  the package's own baselines (:mod:`ffinet_pyg.baselines`), the same numbers ``evaluate`` gives.

Every agent also gets one **motion class**, the first that applies: ``stands`` (current and end
speed under 1 m/s), ``starts`` (current under 1 m/s, end at least 1), ``stops`` (current at least
1, end under 1), ``turns`` (``|turn|`` over 30 degrees), ``speed change`` (current and end speed
differ by more than 3 m/s) and ``cruises`` (the rest). The share of each class and constant
velocity's mean FDE within it say where the difficulty of a dataset comes from.

**Junction approaches** (:func:`junction_approaches`; every vehicle, scored or not, observed at the
current step with all 60 future steps): a vehicle faster than :data:`FAST` m/s now has a junction
ahead where an intersection lane node lies :data:`AHEAD` m ahead of it, within :data:`BESIDE` m of
its heading line; it **brakes** where the path it drives in 6 s (turns included) is under
:data:`BRAKE_SHARE` of what its current speed would cover. A signalised junction makes a share of cars that reach it on red brake,
and a model learns that share as the probability of its slow modes.
"""

from __future__ import annotations

from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np

from ..data.decompose import wrap_angle

DT = 0.1
CHORD = 5                 # steps: 0.5 s chords
MOVING = 2.0              # m/s: a chord this fast has a direction
STOPPED, GOING = 0.5, 3.0  # m/s: stop-and-go thresholds
STILL = 1.0               # m/s: standing, for the motion classes
TURN = 30.0               # degrees: a turn, for the motion classes
SPEED_CHANGE = 3.0        # m/s: a speed change, for the motion classes
MOTION_CLASSES = ("stands", "starts", "stops", "turns", "speed change", "cruises")
PER_AGENT = ("speed", "end_speed", "accel", "yaw_rate", "turn", "cv_fde", "lf_fde")
#: av2 categories scored: focal 3, scored 2
FOCAL, SCORED = 3, 2
#: junction approaches: m/s a fast vehicle; m ahead / beside an intersection lane node counts as
#: ahead; a 6 s path under this share of the current speed's distance is a braking
FAST, AHEAD, BESIDE, BRAKE_SHARE = 6.0, (5.0, 60.0), 4.0, 0.7


def _chords(p: np.ndarray, ok: np.ndarray):
    """0.5 s chord speeds and directions of positions ``p [N, S, 2]`` (valid ``ok [N, S]``)."""
    d = p[:, CHORD:] - p[:, :-CHORD]
    good = ok[:, CHORD:] & ok[:, :-CHORD]
    speed = np.linalg.norm(d, axis=-1) / (CHORD * DT)
    return speed, np.arctan2(d[..., 1], d[..., 0]), good


def agent_futures(data, cfg) -> Dict[str, np.ndarray]:
    """Per-agent predictability figures of one scene graph (the scored agents with a full future)."""
    import torch

    from ..baselines import make_baseline
    from ..data.av2_reader import OBJECT_TYPES

    agent = data["agent"]
    T = agent.x.size(1) + 1
    keep = (agent.y_mask.all(1) & agent.x_mask[:, -1] & ((agent.category == FOCAL) | (agent.category == SCORED)))
    with torch.no_grad():
        cv = make_baseline("constant-velocity", cfg)(data).traj[:, 0, -1]
        lf = make_baseline("lane-following", cfg)(data).traj[:, 0, -1]
    y = agent.y.double().numpy()
    cv_fde = np.linalg.norm(cv.double().numpy() - y[:, -1], axis=-1)
    lf_fde = np.linalg.norm(lf.double().numpy() - y[:, -1], axis=-1)
    # positions over the window in the agent frame: history from the step vectors, backwards from 0
    x, xm = agent.x.double().numpy(), agent.x_mask.numpy()
    n = x.shape[0]
    hist = np.zeros((n, T, 2))
    hist[:, :-1] = -np.cumsum(x[:, ::-1], axis=1)[:, ::-1]
    # a step vector known from the current step back to t: the position at t is known
    tail = np.cumprod(xm[:, ::-1], axis=1)[:, ::-1].astype(bool)
    hist_ok = np.concatenate([tail, np.ones((n, 1), bool)], 1)
    kin = kinematics(np.concatenate([hist, y], 1), np.concatenate([hist_ok, np.ones((n, y.shape[1]), bool)], 1), T)
    k = keep.numpy()
    types = np.array(OBJECT_TYPES)[agent.object_type.numpy()]
    return {"category": agent.category.numpy()[k], "type": types[k], **{key: v[k] for key, v in kin.items()},
            "cv_fde": cv_fde[k], "lf_fde": lf_fde[k]}


def kinematics(pos: np.ndarray, ok: np.ndarray, T: int) -> Dict[str, np.ndarray]:
    """The per-agent figures of the module docstring from positions ``pos [N, S, 2]`` in each agent's
    frame (valid where ``ok``), the current step being ``T - 1``; all future steps valid."""
    n = pos.shape[0]
    speed, direction, good = _chords(pos, ok)
    cur = T - 1 - CHORD                                     # the chord that ends at the current step
    now = speed[:, cur]
    end = speed[:, -1]
    fut = slice(cur, None)
    fs, fd, fg = speed[:, fut], direction[:, fut], good[:, fut]
    acc = np.abs(fs[:, CHORD:] - fs[:, :-CHORD]) / (CHORD * DT)
    accel = np.where(fg[:, CHORD:] & fg[:, :-CHORD], acc, 0.0).max(1)
    moving = fg & (fs > MOVING)
    both = moving[:, CHORD:] & moving[:, :-CHORD]
    rate = np.abs(wrap_angle(fd[:, CHORD:] - fd[:, :-CHORD])) / (CHORD * DT)
    yaw_rate = np.where(both.any(1), (rate * both).sum(1) / np.maximum(both.sum(1), 1), 0.0)
    last = np.where(moving.any(1), moving.shape[1] - 1 - np.argmax(moving[:, ::-1], axis=1), 0)
    turn = np.where(moving.any(1), np.degrees(fd[np.arange(n), last]), 0.0)
    slow = (good & (speed < STOPPED)).any(1)
    fast = (good & (speed > GOING)).any(1)
    cls = np.full(n, MOTION_CLASSES.index("cruises"))
    rules = [("speed change", np.abs(end - now) > SPEED_CHANGE), ("turns", np.abs(turn) > TURN),
             ("stops", (now >= STILL) & (end < STILL)), ("starts", (now < STILL) & (end >= STILL)),
             ("stands", (now < STILL) & (end < STILL))]
    for name, mask in rules:                               # the last assignment wins: first class in order
        cls = np.where(mask, MOTION_CLASSES.index(name), cls)
    return {"speed": now, "end_speed": end, "accel": accel, "yaw_rate": yaw_rate, "turn": turn,
            "stop_and_go": slow & fast, "motion": cls}


def path_length(traj: np.ndarray) -> np.ndarray:
    """Length of paths ``[..., T, 2]`` that start at the origin (an agent-frame future), m: the
    truth's and a forecast mode's are measured alike for the braking rule."""
    steps = np.concatenate([traj[..., :1, :], np.diff(traj, axis=-2)], -2)
    return np.linalg.norm(steps, axis=-1).sum(-1)


def junction_approaches(data) -> Dict[str, np.ndarray]:
    """Per fast vehicle of a scene graph (see the module docstring): ``junction`` (an intersection
    lane node ahead), ``covered`` (the length of its 6 s path over its current speed x 6 s),
    ``speed`` (m/s, over the last 0.5 s) and ``index`` (its agent node)."""
    from ..data.av2_reader import OBJECT_TYPES

    agent, lane = data["agent"], data["lane"]
    x, xm = agent.x.double().numpy(), agent.x_mask.numpy()
    y = agent.y.double().numpy()
    # current speed over the last 0.5 s: the last CHORD step vectors, all observed
    speed = np.linalg.norm(x[:, -CHORD:].sum(1), axis=-1) / (CHORD * DT)
    ok = (agent.y_mask.numpy().all(1) & xm[:, -CHORD:].all(1)
          & (agent.object_type.numpy() == OBJECT_TYPES.index("vehicle")) & (speed > FAST))
    if not ok.any():
        return {"junction": np.zeros(0, bool), "covered": np.zeros(0), "speed": np.zeros(0),
                "index": np.zeros(0, np.int64)}
    pos, heading = agent.pos.double().numpy()[ok], agent.heading.double().numpy()[ok]
    lp = lane.pos.double().numpy()[lane.is_intersection.numpy()]          # [L, 2] scene frame
    rel = lp[None] - pos[:, None]                                           # [A, L, 2]
    c, s = np.cos(heading)[:, None], np.sin(heading)[:, None]
    along, across = c * rel[..., 0] + s * rel[..., 1], -s * rel[..., 0] + c * rel[..., 1]
    ahead = ((along >= AHEAD[0]) & (along <= AHEAD[1]) & (np.abs(across) <= BESIDE)).any(1)
    # the path driven, not the displacement: a car that turns at speed covers its distance too
    covered = path_length(y[ok]) / (speed[ok] * y.shape[1] * DT)
    return {"junction": ahead, "covered": covered, "speed": speed[ok], "index": np.flatnonzero(ok)}


def summarise_approaches(per_scene: List[Dict[str, np.ndarray]]) -> Optional[Dict]:
    """Braking shares of fast vehicles with and without a junction ahead."""
    if not per_scene:
        return None
    j = np.concatenate([s["junction"] for s in per_scene]).astype(bool)
    brake = np.concatenate([s["covered"] for s in per_scene]) < BRAKE_SHARE
    out: Dict = {"fast_vehicles": int(len(j)), "junction_ahead_share": float(j.mean()) if len(j) else None}
    for name, m in (("junction_ahead", j), ("no_junction_ahead", ~j)):
        out[name] = {"n": int(m.sum()), "brake_share": float(brake[m].mean()) if m.any() else None}
    return out


def format_approaches(results: List[Dict]) -> str:
    """One small table: a column per root."""
    from .stats import root_labels

    names = root_labels([r["root"] for r in results])
    cells = [r.get("junction_approach") for r in results]
    share = lambda c, k: ("-" if not c or c[k]["brake_share"] is None  # noqa: E731
                          else f"{100 * c[k]['brake_share']:.0f} % of {c[k]['n']}")
    rows = [[f"fast vehicles (> {FAST:g} m/s, full future)"] + [str(c["fast_vehicles"]) if c else "0" for c in cells],
            ["  with an intersection ahead"] + ["-" if not c or c["junction_ahead_share"] is None
                                                else f"{100 * c['junction_ahead_share']:.0f} %" for c in cells],
            ["  braking, intersection ahead"] + [share(c, "junction_ahead") for c in cells],
            ["  braking, none ahead"] + [share(c, "no_junction_ahead") for c in cells]]
    header = [f"junction approaches (braking: under {BRAKE_SHARE:g} of the speed's 6 s distance)"] + names
    widths = [max(len(str(x[i])) for x in rows + [header]) for i in range(len(header))]
    fmt = lambda xs: "  ".join(str(x).ljust(w) if i == 0 else str(x).rjust(w)  # noqa: E731
                               for i, (x, w) in enumerate(zip(xs, widths)))
    return "\n".join(["", fmt(header), fmt(["-" * w for w in widths])] + [fmt(r) for r in rows])


def scene_records(scenario_dir: Path, cfg) -> Tuple[Dict[str, np.ndarray], Dict[str, np.ndarray]]:
    """:func:`agent_futures` and :func:`junction_approaches` of one scenario, processed once."""
    from ..data.dataset import process_scene

    data = process_scene(scenario_dir, cfg)
    return agent_futures(data, cfg), junction_approaches(data)


def _group_summary(rows: Dict[str, np.ndarray], mask: np.ndarray) -> Optional[Dict]:
    n = int(mask.sum())
    if n == 0:
        return None
    out: Dict = {"agents": n}
    for key in PER_AGENT:
        v = rows[key][mask]
        p10, p50, p90 = np.percentile(v, [10, 50, 90])
        out[key] = {"median": float(p50), "p10": float(p10), "p90": float(p90), "mean": float(v.mean()), "n": n}
    out["stop_and_go_share"] = float(rows["stop_and_go"][mask].mean())
    out["motion"] = {}
    for i, name in enumerate(MOTION_CLASSES):
        sel = mask & (rows["motion"] == i)
        out["motion"][name] = {"share": float(sel.sum() / n),
                               "cv_fde": float(rows["cv_fde"][sel].mean()) if sel.any() else None,
                               "lf_fde": float(rows["lf_fde"][sel].mean()) if sel.any() else None}
    return out


def summarise(per_scene: List[Dict[str, np.ndarray]]) -> Dict[str, Dict]:
    """Groups: ``focal``, ``scored`` (category 2, the focal track excluded) and ``type:<t>`` (focal and
    scored tracks of that object type)."""
    if not per_scene:
        return {}
    rows = {k: np.concatenate([s[k] for s in per_scene]) for k in per_scene[0]}
    groups = {"focal": rows["category"] == FOCAL, "scored": rows["category"] == SCORED}
    for t in sorted(set(rows["type"].tolist())):
        groups[f"type:{t}"] = rows["type"] == t
    return {g: s for g, m in groups.items() if (s := _group_summary(rows, m)) is not None}


def _fmt(d, digits=1):
    return f"{d['median']:.{digits}f} ({d['p10']:.{digits}f}-{d['p90']:.{digits}f})"


def format_futures(results: List[Dict]) -> str:
    """One table per group: a column per root."""
    from .stats import root_labels

    names = root_labels([r["root"] for r in results])
    groups = []
    for r in results:
        for g in r.get("futures", {}):
            if g not in groups:
                groups.append(g)
    lines = []
    for g in groups:
        rows = []
        cells = [r.get("futures", {}).get(g) for r in results]
        rows.append(["agents"] + [str(c["agents"]) if c else "-" for c in cells])
        for label, key, digits in (("speed now (m/s)", "speed", 1), ("speed at 6 s (m/s)", "end_speed", 1),
                                   ("max |long. accel| (m/s^2)", "accel", 1), ("yaw rate (rad/s)", "yaw_rate", 3),
                                   ("course change (deg)", "turn", 0)):
            rows.append([label] + [_fmt(c[key], digits) if c else "-" for c in cells])
        rows.append(["stop-and-go in 11 s"] + [f"{100 * c['stop_and_go_share']:.0f} %" if c else "-" for c in cells])
        rows.append(["constant velocity FDE 6 s (mean)"] + [f"{c['cv_fde']['mean']:.2f}" if c else "-" for c in cells])
        rows.append(["lane following FDE 6 s (mean)"] + [f"{c['lf_fde']['mean']:.2f}" if c else "-" for c in cells])
        for m in MOTION_CLASSES:
            rows.append([f"  {m}: share, CV FDE"] + [
                "-" if not c else (f"{100 * c['motion'][m]['share']:.0f} %, "
                                   + ("-" if c['motion'][m]['cv_fde'] is None else f"{c['motion'][m]['cv_fde']:.1f}"))
                for c in cells])
        header = [f"future of {g} agents: median (p10-p90)"] + names
        widths = [max(len(str(x[i])) for x in rows + [header]) for i in range(len(header))]
        fmt = lambda xs: "  ".join(str(x).ljust(w) if i == 0 else str(x).rjust(w)  # noqa: E731
                                   for i, (x, w) in enumerate(zip(xs, widths)))
        lines += ["", fmt(header), fmt(["-" * w for w in widths])] + [fmt(r) for r in rows]
    return "\n".join(lines)


__all__ = ["agent_futures", "kinematics", "scene_records", "summarise", "format_futures", "MOTION_CLASSES",
           "junction_approaches", "path_length", "summarise_approaches", "format_approaches"]
