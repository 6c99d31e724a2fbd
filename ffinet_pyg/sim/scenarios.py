"""Cutting a simulation into Argoverse 2 scenarios, as recorded from an ego vehicle.

Windows of 110 steps (50 observed, 60 future, 11 s) start every ``stride`` steps after a
warm-up. Each window gets one focal track, drawn from the passenger cars that are present for
all 110 steps and move at least ``min_focal_path`` metres, and one **ego AV**: another passenger
car present for all 110 steps that keeps the focal agent within 90 % of the sensor range
throughout. What is written is what the AV would have recorded (:mod:`.recording`): agents
only at the steps they are within the sensor range of the AV and not occluded, with a tracker's noise, plus
parked and standing objects along the kerbs. The AV's own track is ``track_id "AV"``. Categories
follow av2's, on the steps actually recorded:

* FOCAL_TRACK: the focal agent;
* SCORED_TRACK: other agents recorded for all 110 steps within ``scored_radius`` metres of the
  focal agent at the current step (the nearest ``max_scored``);
* UNSCORED_TRACK: other agents recorded for all 50 observed steps, and the AV (as in av2);
* TRACK_FRAGMENT: the rest (entering or leaving the sensor range, occluded stationary objects).

A window in which any recorded agent collides or is teleported by SUMO is dropped. The map is
the network cropped to a box ``map_radius`` metres around the AV's path (Argoverse 2's map
archives cover the AV's surroundings, not every track: the shared real scene's map spans
about 100 x 195 m around the AV while its tracks reach 125 m away).
"""

from __future__ import annotations

import uuid
from dataclasses import dataclass
from typing import Dict, Iterator, List, Optional

import numpy as np

from .network import RoadMap
from .recording import (RecordingRules, coast, in_sensor_range, line_of_sight, occlude, parked_objects, split_runs,
                        tracker_noise)
from .traffic import Tracks

OBSERVED, FUTURE = 50, 60
WINDOW = OBSERVED + FUTURE
#: part of every scenario id, so a scene cached from an older generator's output is never reused
#: (2: ego AV, sensor range, tracker noise, parked objects, lane widths; 3: ``generate.GeneratorRules``:
#: junctions 1.5x farther apart, turning ratios, maps cropped 40 m around the AV; 4: junctions 2x
#: farther apart, a fifth of the networks random layouts, evaluation splits from 6 networks a 300 scenes;
#: 5: speed limits of 25-40 km/h instead of 40-60; 6: pedestrian tracks without SUMO's jumps and with 0.3x the tracker noise;
#: 7: the tracker's start-up transient, ``recording.birth_transient``; 8: junction turns capped at 3 m/s^2 of
#: mean lateral acceleration, ``generate.GeneratorRules.turn_lateral_accel``; 9: 150 s of warm-up
#: before the first window of every split, ``generate.GeneratorRules.warmup_s``; 10: a quarter of the
#: pedestrians stroll at 0.3-0.9 m/s, ``generate.GeneratorRules.stroller_share``). Options that are off
#: (``GeneratorRules.runner_share``, ``line_of_sight``) leave the output as it is
GENERATOR_VERSION = 10


@dataclass
class WindowRules:
    warmup_steps: int = 600
    stride: int = 10
    scored_radius: float = 40.0
    max_scored: int = 6
    min_focal_path: float = 10.0
    #: m/s: the focal agent's speed at the current step (its true 0.5 s chord) is at least this
    min_focal_speed: float = 0.0
    map_radius: float = 60.0
    focal_per_window: int = 2


@dataclass
class Cut:
    """One scenario cut from a run, as recorded: ready to write."""

    scenario_id: str
    start: int
    ids: List[str]
    object_type: List[str]  # av2 ObjectType values
    category: np.ndarray    # [n] av2 TrackCategory values
    position: np.ndarray    # [n, 110, 2] (with the tracker's noise)
    heading: np.ndarray     # [n, 110]
    velocity: np.ndarray    # [n, 110, 2]
    valid: np.ndarray       # [n, 110] recorded steps
    focal_id: str
    map_dict: Dict


def cut_scenarios(tracks: Tracks, road: RoadMap, rng: np.random.Generator, namespace: str,
                  rules: Optional[WindowRules] = None, limit: Optional[int] = None,
                  stats: Optional[Dict[str, int]] = None, recording: Optional[RecordingRules] = None) -> Iterator[Cut]:
    rules = rules or WindowRules()
    recording = recording or RecordingRules()
    stats = stats if stats is not None else {}
    steps = tracks.valid.shape[1]
    cars = np.array([t == "vehicle" for t in tracks.object_type])
    made = 0
    for start in range(rules.warmup_steps, steps - WINDOW + 1, rules.stride):
        if limit is not None and made >= limit:
            return
        w = slice(start, start + WINDOW)
        valid = tracks.valid[:, w]
        full = valid.all(1)
        pos = tracks.position[:, w]
        clean = ~tracks.incident[:, w].any(1)
        path = np.where(full, np.linalg.norm(np.diff(pos, axis=1), axis=-1).sum(1), 0.0)
        cur = OBSERVED - 1
        speed_now = np.linalg.norm(pos[:, cur] - pos[:, cur - 5], axis=-1) / 0.5
        candidates = np.flatnonzero(full & cars & (path >= rules.min_focal_path) & clean
                                    & (speed_now >= rules.min_focal_speed))
        if len(candidates) == 0:
            stats["no_focal_candidate"] = stats.get("no_focal_candidate", 0) + 1
            continue
        for focal in rng.choice(candidates, size=min(rules.focal_per_window, len(candidates)), replace=False):
            if limit is not None and made >= limit:
                return
            cut = _cut(tracks, road, rules, recording, rng, namespace, start, int(focal), valid, full & cars & clean,
                       pos, stats)
            if cut is not None:
                made += 1
                yield cut


def _cut(tracks: Tracks, road: RoadMap, rules: WindowRules, rec: RecordingRules, rng: np.random.Generator,
         namespace: str, start: int, focal: int, valid: np.ndarray, ego_ok: np.ndarray, pos: np.ndarray,
         stats: Dict) -> Optional[Cut]:
    """The scenario of one (window, focal agent) as an ego AV records it, or None when it cannot be used."""
    w = slice(start, start + WINDOW)
    gap = np.linalg.norm(pos - pos[focal][None], axis=-1).max(1)                 # [A] farthest from the focal
    egos = np.flatnonzero(ego_ok & (gap <= 0.9 * rec.sensor_range))
    egos = egos[egos != focal]
    if len(egos) == 0:
        stats["no_ego_vehicle"] = stats.get("no_ego_vehicle", 0) + 1
        return None
    ego = int(rng.choice(egos))
    seen = in_sensor_range(pos, valid, pos[ego], rec.sensor_range)
    seen[ego] = valid[ego]
    keep = np.zeros(len(seen), dtype=bool)
    keep[[ego, focal]] = True
    seen = occlude(seen, keep, rng, rec)
    agents = np.flatnonzero(seen.sum(1) >= rec.min_track_steps)
    if tracks.incident[agents, w].any():
        stats["dropped_incident"] = stats.get("dropped_incident", 0) + 1
        return None
    extra = parked_objects(road.kerbs, pos[ego], rng, rec, WINDOW)
    if rec.line_of_sight:
        return _cut_in_sight(tracks, road, rules, rec, rng, namespace, start, focal, ego, valid, pos, seen, extra, stats)
    sv = seen[agents]
    cur = OBSERVED - 1
    category = _categories(sv, np.linalg.norm(pos[agents, cur] - pos[focal, cur], axis=1), agents, focal, ego, rules)
    ids = ["AV" if a == ego else tracks.ids[a] for a in agents]
    types = [tracks.object_type[a] for a in agents]
    position, heading, valid_out = pos[agents], tracks.heading[agents, w], sv
    if extra:
        ids += [f"parked-{k}" for k in range(len(extra))]
        types += [o["type"] for o in extra]
        category = np.concatenate([category, np.where([o["valid"][:OBSERVED].all() for o in extra], 1, 0)])
        position = np.concatenate([position, np.stack([o["position"] for o in extra])])
        heading = np.concatenate([heading, np.stack([o["heading"] for o in extra])])
        valid_out = np.concatenate([valid_out, np.stack([o["valid"] for o in extra])])
    return _finish(tracks, road, rules, rec, rng, namespace, start, focal, ego, pos, ids, types, category, position,
                   heading, valid_out, stats)


def _categories(valid: np.ndarray, dist: np.ndarray, agent: np.ndarray, focal: int, ego: int,
                rules: WindowRules) -> np.ndarray:
    """av2's track categories of the recorded rows (module docstring): ``valid [R, 110]``, ``dist``
    from the focal agent at the current step (inf: never scored), ``agent`` the simulated agent of each
    row (the focal one and the AV get their own categories)."""
    category = np.where(valid[:, :OBSERVED].all(1), 1, 0)
    near = np.flatnonzero(valid.all(1) & (dist <= rules.scored_radius) & (agent != focal) & (agent != ego))
    near = near[np.argsort(dist[near])][:rules.max_scored]
    category[near] = 2
    category[agent == focal] = 3
    category[agent == ego] = 1
    return category


def _cut_in_sight(tracks: Tracks, road: RoadMap, rules: WindowRules, rec: RecordingRules, rng: np.random.Generator,
                  namespace: str, start: int, focal: int, ego: int, valid: np.ndarray, pos: np.ndarray,
                  seen: np.ndarray, extra: List[Dict], stats: Dict) -> Optional[Cut]:
    """The rest of :func:`_cut` with the line of sight (``rec.line_of_sight``): every object within
    sensor range, the parked ones included, hides and is hidden (``recording.line_of_sight``); a
    tracker coasts through short gaps and writes each run it keeps apart as a track of its own."""
    w = slice(start, start + WINDOW)
    rows = np.flatnonzero(in_sensor_range(pos, valid, pos[ego], rec.sensor_range).any(1))   # the rest hide nothing
    m = len(rows)
    types_all = [tracks.object_type[a] for a in rows] + [o["type"] for o in extra]
    position_all, heading_all = pos[rows], tracks.heading[rows, w]
    present, seen_all = valid[rows], seen[rows]
    if extra:
        position_all = np.concatenate([position_all, np.stack([o["position"] for o in extra])])
        heading_all = np.concatenate([heading_all, np.stack([o["heading"] for o in extra])])
        present = np.concatenate([present, np.ones((len(extra), WINDOW), dtype=bool)])
        seen_all = np.concatenate([seen_all, np.stack([o["valid"] for o in extra])])
    hidden = line_of_sight(position_all, heading_all, present, types_all, pos[ego])
    hidden[np.isin(rows, [ego, focal]).nonzero()[0]] = False
    visible = coast(seen_all & ~hidden, rec.coast_steps) & seen_all
    source, valid_out, rank = split_runs(visible, rec.min_track_steps)
    agent = np.full(len(source), -1)                                 # the simulated agent of each row, -1: parked
    simulated = source < m
    agent[simulated] = rows[source[simulated]]
    base = [("AV" if a == ego else tracks.ids[a]) if a >= 0 else f"parked-{k - m}" for a, k in zip(agent, source)]
    ids = [b if r == 0 else f"{b}~{r}" for b, r in zip(base, rank)]
    types = [types_all[k] for k in source]
    cur = OBSERVED - 1
    dist = np.linalg.norm(position_all[source, cur] - pos[focal, cur], axis=1)
    category = _categories(valid_out, np.where(simulated, dist, np.inf), agent, focal, ego, rules)
    return _finish(tracks, road, rules, rec, rng, namespace, start, focal, ego, pos, ids, types, category,
                   position_all[source], heading_all[source], valid_out, stats)


def _finish(tracks: Tracks, road: RoadMap, rules: WindowRules, rec: RecordingRules, rng: np.random.Generator,
            namespace: str, start: int, focal: int, ego: int, pos: np.ndarray, ids: List[str], types: List[str],
            category: np.ndarray, position: np.ndarray, heading: np.ndarray, valid_out: np.ndarray,
            stats: Dict) -> Optional[Cut]:
    """The recorded tracks with the tracker's noise, the cropped map and the scenario id."""
    exact = np.array([i == "AV" for i in ids])
    position, heading, velocity = tracker_noise(position, heading, valid_out, types, exact, rng, rec)
    path = pos[ego]
    lo, hi = path.min(0) - rules.map_radius, path.max(0) + rules.map_radius
    map_dict = road.crop(lo, hi)
    if not map_dict["lane_segments"]:
        stats["no_lanes"] = stats.get("no_lanes", 0) + 1
        return None
    sid = str(uuid.uuid5(uuid.NAMESPACE_URL, f"ffinet-sumo/{GENERATOR_VERSION}/{namespace}/{start}/{tracks.ids[focal]}"))
    return Cut(sid, start, ids, types, category, position, heading, velocity, valid_out, tracks.ids[focal], map_dict)


def to_av2_scenario(cut: Cut, city: str, observed_only: bool = False):
    """The cut as av2's ``ArgoverseScenario`` (``observed_only``: the 50 observed steps, as the test split):
    for callers that want av2's objects; the generator writes files with :func:`write_av2_scenario`,
    tested to give the table av2's serializer makes from this."""
    from av2.datasets.motion_forecasting.data_schema import (ArgoverseScenario, ObjectState, ObjectType, Track,
                                                             TrackCategory)

    n = OBSERVED if observed_only else WINDOW
    out = []
    for k, tid in enumerate(cut.ids):
        valid = cut.valid[k, :n]
        pos, head, vel = cut.position[k], cut.heading[k], cut.velocity[k]
        states = [ObjectState(observed=bool(t < OBSERVED), timestep=int(t), position=(float(pos[t, 0]), float(pos[t, 1])),
                              heading=float(head[t]), velocity=(float(vel[t, 0]), float(vel[t, 1])))
                  for t in np.flatnonzero(valid)]
        if not states:
            continue
        out.append(Track(track_id=tid, object_states=states, object_type=ObjectType(cut.object_type[k]),
                         category=TrackCategory(int(cut.category[k]))))
    timestamps = (np.arange(n) + cut.start).astype(np.int64) * 100_000_000
    return ArgoverseScenario(scenario_id=cut.scenario_id, timestamps_ns=timestamps, tracks=out,
                             focal_track_id=cut.focal_id, city_name=city, map_id=None, slice_id=None)


def write_av2_scenario(path, cut: Cut, city: str, observed_only: bool = False) -> None:
    """Write the cut as av2's scenario parquet: the table ``to_av2_scenario`` + av2's
    ``serialize_argoverse_scenario_parquet`` write (same columns, dtypes and row order; tested),
    built from the arrays in one go instead of a DataFrame column by column per track (which took
    120 ms a scenario, most of the generator's time)."""
    import pandas as pd

    n = OBSERVED if observed_only else WINDOW
    valid = cut.valid[:, :n]
    rows, steps = np.nonzero(valid)                        # track-major, then time: av2's order
    ids = np.asarray(cut.ids, dtype=object)
    types = np.asarray(cut.object_type, dtype=object)
    num = len(rows)
    start = int(cut.start) * 100_000_000
    frame = pd.DataFrame({
        "observed": steps < OBSERVED,
        "track_id": ids[rows],
        "object_type": types[rows],
        "object_category": np.asarray(cut.category, dtype=np.int64)[rows],
        "timestep": steps.astype(np.int64),
        "position_x": cut.position[rows, steps, 0].astype(np.float64),
        "position_y": cut.position[rows, steps, 1].astype(np.float64),
        "heading": cut.heading[rows, steps].astype(np.float64),
        "velocity_x": cut.velocity[rows, steps, 0].astype(np.float64),
        "velocity_y": cut.velocity[rows, steps, 1].astype(np.float64),
    })
    frame["scenario_id"] = cut.scenario_id
    frame["start_timestamp"] = np.int64(start)
    frame["end_timestamp"] = np.int64(start + (n - 1) * 100_000_000)
    frame["num_timestamps"] = n
    frame["focal_track_id"] = cut.focal_id
    frame["city"] = city
    assert len(frame) == num
    frame.to_parquet(path)
