"""Traffic on a SUMO network: ``randomTrips`` demand and a libsumo run at 0.1 s steps.

Demand: passenger cars, buses, motorcycles and bicycles (each from its own ``randomTrips`` run,
with SUMO's vehicle classes) and pedestrians on the sidewalks and crossings. The run reads
every agent's state each step through libsumo subscriptions and returns dense arrays. Vehicle
positions are converted from SUMO's front bumper to the bounding-box centre Argoverse 2 uses;
SUMO angles (degrees, clockwise from north) become headings (radians, counter-clockwise from
+x). Lane changes last 2 s (``--lanechange.duration``) instead of SUMO's one-step jump.
Collisions and teleports are recorded per step, and SUMO's warnings go to a log that is
counted instead of printed.
"""

from __future__ import annotations

import contextlib
import io
import os
import subprocess
import sys
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from .network import sumo_home

#: SUMO vehicle class -> (av2 object type, trips period factor)
DEMAND = {"passenger": ("vehicle", 1.0), "bus": ("bus", 12.0), "motorcycle": ("motorcyclist", 6.0),
          "bicycle": ("cyclist", 4.0)}
STEP = 0.1


def make_routes(net: Path, workdir: Path, rng: np.random.Generator, duration: float, density: float,
                turn_ratios: Optional[Sequence[float]] = None) -> List[Path]:
    """Trip files for every vehicle class and for pedestrians (``randomTrips.py``).

    ``turn_ratios`` (per cent turning right, going straight, turning left at a junction): vehicles
    keep their ``randomTrips`` departure but drive on by those ratios (SUMO's ``jtrrouter``) until
    they leave the network, instead of taking the shortest path to a random destination edge; on a
    grid a shortest path between random edges turns at a junction in about every third."""
    tool = sumo_home() / "tools" / "randomTrips.py"
    files = []
    base_period = 1.0 / density
    for vclass, (_, factor) in DEMAND.items():
        out = workdir / f"trips_{vclass}.xml"
        cmd = [sys.executable, str(tool), "-n", str(net), "-o", str(out), "--prefix", vclass[:3],
               "--period", f"{base_period * factor:.3f}", "-e", f"{duration:.0f}", "--validate",
               "--seed", str(int(rng.integers(1 << 30))), "--fringe-factor", "5", "--vehicle-class", vclass,
               "--min-distance", "100"]
        res = subprocess.run(cmd, capture_output=True, text=True, cwd=workdir)   # its side files stay there
        if res.returncode == 0 and out.exists() and "<trip" in out.read_text():
            if turn_ratios is not None:
                out = _turn_routes(net, out, workdir / f"routes_{vclass}.xml", turn_ratios, rng)
                if out is None:
                    continue
            files.append(out)
    out = workdir / "trips_ped.xml"
    cmd = [sys.executable, str(tool), "-n", str(net), "-o", str(out), "--prefix", "ped", "--pedestrians",
           "--period", f"{base_period * 3:.3f}", "-e", f"{duration:.0f}", "--seed", str(int(rng.integers(1 << 30))),
           "--min-distance", "50"]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=workdir)
    if res.returncode == 0 and out.exists() and "<person" in out.read_text():
        files.append(out)
    if not files:
        raise RuntimeError(f"randomTrips produced no trips on {net}")
    return files


def _turn_routes(net: Path, trips: Path, out: Path, ratios: Sequence[float], rng: np.random.Generator) -> Optional[Path]:
    """``trips`` routed by junction turning ratios (``jtrrouter``); None when it routes nothing."""
    from xml.etree import ElementTree as ET

    # jtrrouter would try to reach each trip's destination edge: keep the departure only
    tree = ET.parse(trips)
    for trip in tree.getroot().iter("trip"):
        trip.attrib.pop("to", None)
        trip.attrib.pop("via", None)
    sources = trips.with_suffix(".sources.xml")
    tree.write(sources)
    cmd = [str(sumo_home() / "bin" / "jtrrouter"), "-n", str(net), "-r", str(sources), "-o", str(out),
           "--turn-defaults", ",".join(f"{r:g}" for r in ratios), "--accept-all-destinations", "false",
           "--ignore-errors", "true", "--no-step-log", "true", "--seed", str(int(rng.integers(1 << 30))),
           "--max-edges-factor", "2"]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=out.parent)
    if res.returncode != 0 or not out.exists() or "<vehicle" not in out.read_text():
        return None
    return out


@dataclass
class Tracks:
    """Every agent of a run on a dense ``[agents, steps]`` grid."""

    ids: List[str]
    object_type: List[str]        # av2 ObjectType value per agent
    position: np.ndarray          # [A, S, 2] bounding-box centre
    heading: np.ndarray           # [A, S]
    velocity: np.ndarray          # [A, S, 2]
    valid: np.ndarray             # [A, S]
    incident: np.ndarray          # [A, S] collided or teleported at that step
    warnings: Counter


@contextlib.contextmanager
def output_to(path: Path):
    """Send this process's stdout and stderr (file descriptors 1 and 2, so SUMO's C++ output
    too) to ``path`` while the block runs."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = os.dup(1), os.dup(2)
    with open(path, "ab") as f:
        os.dup2(f.fileno(), 1)
        os.dup2(f.fileno(), 2)
        try:
            yield
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            os.close(saved[0])
            os.close(saved[1])


def import_libsumo():
    """libsumo, imported without its note about the pyarrow version it was built against
    (the note is harmless here: av2's pyarrow and libsumo are used side by side, tested)."""
    with contextlib.redirect_stdout(io.StringIO()):
        import libsumo
    return libsumo


#: m per 0.1 s step: a move farther than this between two consecutive steps is not physical (30 m/s
#: for a vehicle; 10 m/s for a pedestrian). SUMO moves a person between the stages of its walk, and
#: a long vehicle's centre swings when its heading flips; such steps are marked as incidents, so that
#: no scenario records them (as teleports are). The default data had them in 3 % (version 3,
#: pedestrians) and 0.5 % (version 4, buses) of scenes.
MAX_STEP = {"pedestrian": 1.0}
MAX_STEP_DEFAULT = 3.0


def implausible_steps(position: np.ndarray, valid: np.ndarray, kinds: Sequence[str]) -> np.ndarray:
    """``[A, S]``: both ends of every step between consecutive valid steps longer than
    :data:`MAX_STEP` for the agent's type."""
    limit = np.array([MAX_STEP.get(k, MAX_STEP_DEFAULT) for k in kinds])[:, None]
    both = valid[:, 1:] & valid[:, :-1]
    jump = both & (np.linalg.norm(np.diff(position, axis=1), axis=-1) > limit)
    out = np.zeros_like(valid)
    out[:, 1:] |= jump
    out[:, :-1] |= jump
    return out


#: m per 0.1 s step, squared: a pedestrian's step vector that differs from the mean of its two
#: neighbours by more than this (10 m/s^2) is a jump of SUMO's, not a walk. SUMO moves a person
#: forward by 0.2-0.9 m in one step where its walk passes from a sidewalk to a walking area or a
#: crossing: 12.5 % of version 5's moving pedestrian tracks on the holdout split held one (steps of
#: 3.9-4.3 m/s between steps of 1.1-1.3; ``sim stats``, "tracks with a jump"), none of the real
#: ones. Below :data:`MAX_STEP`, so no window was dropped for them.
PEDESTRIAN_JUMP = 0.1
#: steps over which a removed jump is given back: positions after it are shifted back by the jump,
#: less 1/``JUMP_RAMP`` of it each step, so the track rejoins SUMO's after 2 s at about 0.15 m/s of
#: extra speed instead of at once
JUMP_RAMP = 20


def smooth_pedestrian_jumps(position: np.ndarray, valid: np.ndarray, kinds: Sequence[str]) -> np.ndarray:
    """``position`` ``[A, S, 2]`` with every pedestrian jump (:data:`PEDESTRIAN_JUMP`) spread over the
    :data:`JUMP_RAMP` steps after it: the jump's excess over its neighbours' mean step is taken out
    of the step and given back linearly. Other agents, steps without a valid neighbour on both sides
    and steps longer than :data:`MAX_STEP` (left to :func:`implausible_steps`, which drops their
    window) are left as they are."""
    out = position.copy()
    ped = np.array([k == "pedestrian" for k in kinds], dtype=bool)
    if not ped.any() or position.shape[1] < 3:
        return out
    step = np.diff(position, axis=1)                                   # [A, S-1, 2]: t -> t+1
    ok = valid[:, 1:] & valid[:, :-1]
    both = ok[:, 1:-1] & ok[:, :-2] & ok[:, 2:]                        # steps 1..S-3 with neighbours
    excess = step[:, 1:-1] - 0.5 * (step[:, :-2] + step[:, 2:])
    size = np.where(both, np.linalg.norm(excess, axis=-1), 0.0)
    # a jump's two neighbours differ from their own neighbours by half as much: only the peak counts
    pad = np.pad(size, ((0, 0), (1, 1)))
    peak = (size >= pad[:, :-2]) & (size > pad[:, 2:])
    # longer steps than a pedestrian can make stay as they are: implausible_steps marks them incidents
    short = np.linalg.norm(step[:, 1:-1], axis=-1) <= MAX_STEP["pedestrian"]
    jump = both & ped[:, None] & peak & short & (size > PEDESTRIAN_JUMP)
    agents, at = np.nonzero(jump)
    s = position.shape[1]
    for i, k in zip(agents, at + 1):                                  # step k: position k -> k + 1
        after = np.arange(k + 1, s)
        share = np.clip(1.0 - (after - (k + 1)) / JUMP_RAMP, 0.0, 1.0)
        out[i, after] -= share[:, None] * excess[i, k - 1]
    return np.where(valid[..., None], out, position)


def simulate(net: Path, routes: List[Path], duration: float, seed: int, log: Path,
             imperfection: Optional[float] = None, runner_share: float = 0.0,
             runner_speeds: Tuple[float, float] = (3.0, 6.0), stroller_share: float = 0.0,
             stroller_speeds: Tuple[float, float] = (0.3, 1.0)) -> Tracks:
    """Run SUMO through libsumo and read every state; SUMO's messages go to ``log``.
    ``imperfection``: the car-following model's driver imperfection ``sigma`` for every vehicle
    (Krauss' random dawdling; SUMO's default 0.5), ``None`` keeps SUMO's. ``runner_share``: the
    chance that a pedestrian, as it sets off, is a runner, whose top speed is drawn uniformly from
    ``runner_speeds`` (m/s; SUMO's walkers then move at about 0.9x it). ``stroller_share``: the chance
    that it strolls instead, its top speed drawn uniformly from ``stroller_speeds`` (the same 0.9x);
    both shares are of all pedestrians and sum to at most 1. Every other pedestrian keeps SUMO's walking speed, 1.1-1.5 m/s. Drawn from
    ``seed`` on a stream of their own, so a run is reproducible, and with both shares 0 no draw is
    made (the traffic of every earlier version is unchanged)."""
    for name, share, (lo, hi) in (("runner", runner_share, runner_speeds), ("stroller", stroller_share, stroller_speeds)):
        if not 0.0 <= share <= 1.0:
            raise ValueError(f"{name}_share must lie in [0, 1], got {share}")
        if not 0.0 < lo <= hi:
            raise ValueError(f"{name}_speeds must be (low, high) with 0 < low <= high, got {(lo, hi)}")
    if runner_share + stroller_share > 1.0:
        raise ValueError(f"runner_share + stroller_share must be at most 1, got {runner_share} + {stroller_share}")
    with output_to(log):
        tracks = _simulate(net, routes, duration, seed, log, imperfection, runner_share, tuple(runner_speeds),
                           stroller_share, tuple(stroller_speeds))
    tracks.warnings = count_warnings(log)
    return tracks


def _simulate(net: Path, routes: List[Path], duration: float, seed: int, log: Path,
              imperfection: Optional[float], runner_share: float, runner_speeds: Tuple[float, float],
              stroller_share: float, stroller_speeds: Tuple[float, float]) -> Tracks:
    traci = import_libsumo()
    runners = np.random.default_rng([seed, 6])     # its own stream: no other draw moves
    from libsumo import constants as tc

    cmd = [str(sumo_home() / "bin" / "sumo"), "-n", str(net), "-r", ",".join(map(str, routes)),
           "--step-length", f"{STEP}", "--begin", "0", "--end", f"{duration:.1f}", "--seed", str(seed),
           "--no-step-log", "true", "--lanechange.duration", "2",
           "--collision.action", "warn", "--collision.check-junctions", "true", "--time-to-teleport", "90",
           "--ignore-route-errors", "true", "--duration-log.disable", "true"]
    traci.start(cmd)
    variables = [tc.VAR_POSITION, tc.VAR_ANGLE, tc.VAR_SPEED]
    index: Dict[str, int] = {}
    kinds: List[str] = []
    lengths: List[float] = []
    rows: List[tuple] = []
    incidents: List[tuple] = []
    steps = int(round(duration / STEP))
    try:
        for step in range(steps):
            traci.simulationStep()
            for vid in traci.simulation.getDepartedIDList():
                traci.vehicle.subscribe(vid, variables)
                if imperfection is not None:
                    traci.vehicle.setImperfection(vid, imperfection)
                index[vid] = len(kinds)
                vclass = traci.vehicle.getVehicleClass(vid)
                kinds.append(DEMAND.get(vclass, ("vehicle", 0))[0])
                lengths.append(traci.vehicle.getLength(vid))
            for pid in traci.simulation.getDepartedPersonIDList():
                traci.person.subscribe(pid, variables)
                if runner_share or stroller_share:
                    # one draw says who runs, who strolls and who walks at SUMO's own speed
                    u = runners.random()
                    if u < runner_share:
                        traci.person.setSpeed(pid, float(runners.uniform(*runner_speeds)))
                    elif u < runner_share + stroller_share:
                        traci.person.setSpeed(pid, float(runners.uniform(*stroller_speeds)))
                index[pid] = len(kinds)
                kinds.append("pedestrian")
                lengths.append(0.0)
            for vid, r in traci.vehicle.getAllSubscriptionResults().items():
                x, y = r[tc.VAR_POSITION]
                rows.append((index[vid], step, x, y, r[tc.VAR_ANGLE], r[tc.VAR_SPEED]))
            for pid, r in traci.person.getAllSubscriptionResults().items():
                x, y = r[tc.VAR_POSITION]
                rows.append((index[pid], step, x, y, r[tc.VAR_ANGLE], r[tc.VAR_SPEED]))
            for vid in traci.simulation.getCollidingVehiclesIDList():
                if vid in index:
                    incidents.append((index[vid], step))
            for vid in traci.simulation.getStartingTeleportIDList():
                if vid in index:
                    incidents.append((index[vid], step))
    finally:
        traci.close()

    a = np.array(rows, dtype=np.float64).reshape(-1, 6)
    n = len(kinds)
    agent, step = a[:, 0].astype(np.int64), a[:, 1].astype(np.int64)
    heading = np.deg2rad(90.0 - a[:, 4])
    heading = np.arctan2(np.sin(heading), np.cos(heading))
    direction = np.stack([np.cos(heading), np.sin(heading)], -1)
    centre = a[:, 2:4] - 0.5 * np.asarray(lengths)[agent][:, None] * direction   # front bumper -> centre
    position = np.zeros((n, steps, 2))
    position[agent, step] = centre
    head = np.zeros((n, steps))
    head[agent, step] = heading
    velocity = np.zeros((n, steps, 2))
    velocity[agent, step] = a[:, 5:6] * direction
    valid = np.zeros((n, steps), dtype=bool)
    valid[agent, step] = True
    incident = np.zeros((n, steps), dtype=bool)
    for i, s in incidents:
        incident[i, s] = True
    position = smooth_pedestrian_jumps(position, valid, kinds)
    incident |= implausible_steps(position, valid, kinds)
    return Tracks(ids=list(index), object_type=kinds, position=position, heading=head, velocity=velocity,
                  valid=valid, incident=incident, warnings=Counter())


def count_warnings(log: Path) -> Counter:
    """SUMO warnings of a run by kind (their first words)."""
    counts: Counter = Counter()
    if not log.exists():
        return counts
    for line in log.read_text(errors="replace").splitlines():
        if line.startswith("Warning:"):
            words = line[8:].strip().split()
            key = " ".join(w for w in words[:6] if not any(ch.isdigit() for ch in w) and "'" not in w)
            counts[key or "other"] += 1
    return counts
