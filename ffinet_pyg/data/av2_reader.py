"""Fast readers for Argoverse 2 motion-forecasting files.

``read_scenario`` turns ``scenario_<id>.parquet`` into dense numpy arrays with
pyarrow (no Python object per state) and ``read_map`` turns
``log_map_archive_<id>.json`` into flat lane arrays. av2's own loaders
(``load_argoverse_scenario_parquet``, ``ArgoverseStaticMap.from_json``) are the
reference these readers are tested against; they build one Python object per
state and cost tens of milliseconds a scene, so they stay off the hot path.

Every problem with the input raises :class:`~ffinet_pyg.data.errors.SceneError`
naming the file and the problem.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Tuple, Union

import numpy as np

from .errors import SceneError

PathLike = Union[str, Path]

#: av2 ``ObjectType`` values; the index in this tuple is the stored integer.
OBJECT_TYPES: Tuple[str, ...] = (
    "vehicle", "pedestrian", "motorcyclist", "cyclist", "bus", "static",
    "background", "construction", "riderless_bicycle", "unknown",
)
#: av2 ``LaneType`` values.
LANE_TYPES: Tuple[str, ...] = ("VEHICLE", "BIKE", "BUS")
#: av2 ``LaneMarkType`` values.
LANE_MARK_TYPES: Tuple[str, ...] = (
    "DASH_SOLID_YELLOW", "DASH_SOLID_WHITE", "DASHED_WHITE", "DASHED_YELLOW",
    "DOUBLE_SOLID_YELLOW", "DOUBLE_SOLID_WHITE", "DOUBLE_DASH_YELLOW",
    "DOUBLE_DASH_WHITE", "SOLID_YELLOW", "SOLID_WHITE", "SOLID_DASH_WHITE",
    "SOLID_DASH_YELLOW", "SOLID_BLUE", "NONE", "UNKNOWN",
)
#: av2 ``TrackCategory`` values (the stored integer is av2's own).
TRACK_FRAGMENT, UNSCORED_TRACK, SCORED_TRACK, FOCAL_TRACK = 0, 1, 2, 3

_SCENARIO_COLUMNS = (
    "track_id", "object_type", "object_category", "timestep",
    "position_x", "position_y", "heading", "velocity_x", "velocity_y",
    "scenario_id", "focal_track_id", "city", "num_timestamps",
)
#: the kind of value av2's scenario schema holds in each column ("int", "float" or "str").
_COLUMN_KINDS = dict(track_id="str", object_type="str", object_category="int", timestep="int",
                     position_x="float", position_y="float", heading="float", velocity_x="float",
                     velocity_y="float", scenario_id="str", focal_track_id="str", city="str",
                     num_timestamps="int")
#: Argoverse 2 motion-forecasting scenarios are 11 s at 10 Hz: no file may size arrays beyond it.
MAX_TIMESTAMPS = 110
#: |x|, |y| bound (m) on every coordinate read: Argoverse 2 city frames span a few km; beyond
#: this, float32 scene tensors lose centimetres and overflow in squared distances.
COORD_LIMIT = 1.0e6


@dataclass
class ScenarioArrays:
    """All tracks of one scenario on a dense ``[num_tracks, num_steps]`` grid.

    Tracks are ordered by ``track_id`` (the order of av2's own loader).
    Unobserved entries of ``position``/``heading``/``velocity`` are zero and
    ``valid`` is False there.
    """

    path: str
    scenario_id: str
    city: str
    focal_track_id: str
    track_id: np.ndarray      # [N] str
    object_type: np.ndarray   # [N] int64, index into OBJECT_TYPES
    category: np.ndarray      # [N] int64, av2 TrackCategory value
    position: np.ndarray      # [N, S, 2] float64, city frame
    heading: np.ndarray       # [N, S] float64, radians
    velocity: np.ndarray      # [N, S, 2] float64
    valid: np.ndarray         # [N, S] bool

    @property
    def num_steps(self) -> int:
        return self.valid.shape[1]


@dataclass
class MapArrays:
    """Lane segments of one map archive as flat arrays.

    Boundaries are ragged: the points of lane ``s`` are
    ``left_xyz[left_ptr[s]:left_ptr[s + 1]]`` (likewise right).
    Topology refers to lane *indices* (rows), restricted to lanes in this map.
    """

    path: str
    lane_id: np.ndarray          # [S] int64, av2 lane segment ids
    lane_type: np.ndarray        # [S] int64, index into LANE_TYPES
    is_intersection: np.ndarray  # [S] bool
    left_mark: np.ndarray        # [S] int64, index into LANE_MARK_TYPES
    right_mark: np.ndarray       # [S] int64
    left_xyz: np.ndarray         # [P_l, 3] float64
    left_ptr: np.ndarray         # [S + 1] int64
    right_xyz: np.ndarray        # [P_r, 3] float64
    right_ptr: np.ndarray        # [S + 1] int64
    successor: np.ndarray        # [E, 2] int64 rows (lane, its successor)
    left_neighbor: np.ndarray    # [S] int64 lane index or -1
    right_neighbor: np.ndarray   # [S] int64 lane index or -1

    @property
    def num_lanes(self) -> int:
        return len(self.lane_id)


def find_scenario_files(scenario_dir: PathLike) -> Tuple[Path, Path]:
    """Return ``(parquet, map_json)`` of an Argoverse 2 scenario folder."""
    scenario_dir = Path(scenario_dir)
    sid = scenario_dir.name
    parquet = scenario_dir / f"scenario_{sid}.parquet"
    if not parquet.is_file():
        found = sorted(scenario_dir.glob("scenario_*.parquet"))
        if len(found) > 1:
            raise SceneError(scenario_dir, f"ambiguous: {len(found)} scenario_*.parquet files "
                             f"({', '.join(p.name for p in found[:3])}) and none named scenario_{sid}.parquet")
        if not found:
            raise SceneError(parquet, "scenario parquet file not found")
        parquet = found[0]
    map_json = scenario_dir / f"log_map_archive_{sid}.json"
    if not map_json.is_file():
        found = sorted(scenario_dir.glob("log_map_archive_*.json"))
        if len(found) > 1:
            raise SceneError(scenario_dir, f"ambiguous: {len(found)} log_map_archive_*.json files "
                             f"({', '.join(p.name for p in found[:3])}) and none named log_map_archive_{sid}.json")
        if not found:
            raise SceneError(map_json, "map archive (log_map_archive_*.json) not found")
        map_json = found[0]
    return parquet, map_json


def _check_schema(path: Path, table) -> None:
    """Every column holds the kind of value av2's schema gives it, or a SceneError naming it."""
    import pyarrow as pa

    for name, kind in _COLUMN_KINDS.items():
        t = table.schema.field(name).type
        if pa.types.is_dictionary(t):
            t = t.value_type
        ok = {"int": pa.types.is_integer(t),
              "float": pa.types.is_floating(t) or pa.types.is_integer(t),
              "str": pa.types.is_string(t) or pa.types.is_large_string(t)}[kind]
        if not ok:
            want = {"int": "integers", "float": "numbers", "str": "strings"}[kind]
            raise SceneError(path, f"column {name!r} holds {t}, av2's scenario schema has {want} there")
    for name in ("position_x", "position_y", "track_id", "object_type", "object_category", "num_timestamps"):
        if table.column(name).null_count:
            raise SceneError(path, f"column {name!r} has empty (null) values")


def read_scenario(path: PathLike) -> ScenarioArrays:
    """Read ``scenario_<id>.parquet`` into dense arrays (vectorized, pyarrow)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = Path(path)
    if not path.is_file():
        raise SceneError(path, "scenario parquet file not found")
    try:
        # One thread: worker processes already use every core, and the
        # thread pool start-up costs more than it saves on a 2 MB file.
        pf = pq.ParquetFile(path)
        missing = [c for c in _SCENARIO_COLUMNS if c not in pf.schema_arrow.names]
        table = None if missing else pf.read(columns=list(_SCENARIO_COLUMNS), use_threads=False)
    except (pa.ArrowException, OSError) as exc:
        raise SceneError(path, f"cannot read parquet ({exc})") from None
    if missing:
        raise SceneError(path, f"missing columns {missing}")
    _check_schema(path, table)
    if table.num_rows == 0:
        raise SceneError(path, "scenario has no rows")

    def first(name: str):
        return table.column(name)[0].as_py()

    num_steps = first("num_timestamps")
    if num_steps is None or not 1 <= num_steps <= MAX_TIMESTAMPS:
        raise SceneError(path, f"num_timestamps is {num_steps}; Argoverse 2 scenarios have 1 to "
                         f"{MAX_TIMESTAMPS} steps (nothing was allocated)")
    num_steps = int(num_steps)
    # Track ids: dictionary-encode, then renumber so that tracks follow the
    # sorted-id order of av2's loader.
    enc = table.column("track_id").combine_chunks().dictionary_encode()
    names = np.asarray(enc.dictionary.to_pylist(), dtype=object)
    order = np.argsort(names.astype(str), kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    track = rank[enc.indices.to_numpy(zero_copy_only=False)]
    names = names[order]

    step = table.column("timestep").to_numpy(zero_copy_only=False)
    if np.ma.is_masked(step) or table.column("timestep").null_count:
        raise SceneError(path, "column 'timestep' has empty (null) values")
    if step.min() < 0 or step.max() >= num_steps:
        raise SceneError(path, f"timestep outside [0, {num_steps})")
    num_tracks = len(names)
    flat = track * num_steps + step
    if np.bincount(flat).max() > 1:
        raise SceneError(path, "duplicate (track_id, timestep) rows")

    xy = np.stack([table.column("position_x").to_numpy(), table.column("position_y").to_numpy()], -1)
    bad = ~np.isfinite(xy).all(-1)
    if bad.any():
        ids = sorted(set(names[track[bad]]))
        raise SceneError(path, f"non-finite positions (NaN/inf) in tracks {ids[:5]}")
    far = (np.abs(xy) > COORD_LIMIT).any(-1)
    if far.any():
        ids = sorted(set(names[track[far]]))
        raise SceneError(path, f"positions beyond {COORD_LIMIT:.0e} m (e.g. {np.abs(xy[far]).max():.3g}) in "
                         f"tracks {ids[:5]}")

    valid = np.zeros(num_tracks * num_steps, dtype=bool)
    valid[flat] = True
    position = np.zeros((num_tracks * num_steps, 2))
    position[flat] = xy
    heading = np.zeros(num_tracks * num_steps)
    raw_heading = table.column("heading").to_numpy(zero_copy_only=False).astype(np.float64)
    heading[flat] = np.where(np.isfinite(raw_heading), raw_heading, 0.0)
    velocity = np.zeros((num_tracks * num_steps, 2))
    raw_velocity = np.stack([table.column("velocity_x").to_numpy(zero_copy_only=False),
                             table.column("velocity_y").to_numpy(zero_copy_only=False)], -1).astype(np.float64)
    velocity[flat] = np.where(np.isfinite(raw_velocity) & (np.abs(raw_velocity) < COORD_LIMIT), raw_velocity, 0.0)

    # Per-track constants: take them from each track's first row.
    first_row = np.full(num_tracks, -1)
    first_row[track[::-1]] = np.arange(len(track))[::-1]
    type_enc = table.column("object_type").combine_chunks().dictionary_encode()
    type_names = type_enc.dictionary.to_pylist()
    unknown = [t for t in type_names if t not in OBJECT_TYPES]
    if unknown:
        raise SceneError(path, f"unknown object type(s) {unknown}; expected one of {list(OBJECT_TYPES)}")
    type_map = np.asarray([OBJECT_TYPES.index(t) for t in type_names], dtype=np.int64)
    object_type = type_map[type_enc.indices.to_numpy(zero_copy_only=False)[first_row]]
    category = table.column("object_category").to_numpy()[first_row].astype(np.int64)
    if category.min() < TRACK_FRAGMENT or category.max() > FOCAL_TRACK:
        raise SceneError(path, "object_category outside av2's TrackCategory 0..3")

    return ScenarioArrays(
        path=str(path),
        scenario_id=str(first("scenario_id")),
        city=str(first("city")),
        focal_track_id=str(first("focal_track_id")),
        track_id=names.astype(str),
        object_type=object_type,
        category=category,
        position=position.reshape(num_tracks, num_steps, 2),
        heading=heading.reshape(num_tracks, num_steps),
        velocity=velocity.reshape(num_tracks, num_steps, 2),
        valid=valid.reshape(num_tracks, num_steps),
    )


def _polyline(path: Path, lane: Dict, key: str) -> List[Tuple[float, float, float]]:
    try:
        pts = [(p["x"], p["y"], p.get("z", 0.0)) for p in lane[key]]
    except (KeyError, TypeError):
        raise SceneError(path, f"lane {lane.get('id')}: malformed {key}") from None
    if len(pts) < 2:
        raise SceneError(path, f"lane {lane.get('id')}: {key} has {len(pts)} point(s), needs at least 2")
    return pts


def _enum_index(path: Path, lane: Dict, key: str, values: Tuple[str, ...]) -> int:
    value = lane.get(key)
    if value not in values:
        raise SceneError(path, f"lane {lane.get('id')}: unknown {key} {value!r}")
    return values.index(value)


def read_map(path: PathLike) -> MapArrays:
    """Read ``log_map_archive_<id>.json`` into :class:`MapArrays`."""
    path = Path(path)
    if not path.is_file():
        raise SceneError(path, "map archive not found")
    try:
        with open(path, "rb") as f:
            archive = json.load(f)
        lanes = list(archive["lane_segments"].values())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise SceneError(path, f"corrupt map JSON ({exc})") from None
    except (KeyError, AttributeError, TypeError):
        raise SceneError(path, "map JSON has no 'lane_segments' mapping") from None
    if not lanes:
        raise SceneError(path, "map has no lane segments")

    lefts = [_polyline(path, ln, "left_lane_boundary") for ln in lanes]
    rights = [_polyline(path, ln, "right_lane_boundary") for ln in lanes]
    lane_id = np.asarray([ln["id"] for ln in lanes], dtype=np.int64)
    index = {int(i): k for k, i in enumerate(lane_id)}

    succ = [(k, index[int(s)]) for k, ln in enumerate(lanes)
            for s in (ln.get("successors") or []) if int(s) in index]
    succ += [(index[int(p)], k) for k, ln in enumerate(lanes)
             for p in (ln.get("predecessors") or []) if int(p) in index]
    successor = np.unique(np.asarray(succ, dtype=np.int64).reshape(-1, 2), axis=0)

    def neighbor(key: str) -> np.ndarray:
        return np.asarray([index.get(int(ln[key]), -1) if ln.get(key) is not None else -1
                           for ln in lanes], dtype=np.int64)

    def ragged(polys):
        ptr = np.zeros(len(polys) + 1, dtype=np.int64)
        ptr[1:] = np.cumsum([len(p) for p in polys])
        return np.asarray([q for p in polys for q in p], dtype=np.float64), ptr

    left_xyz, left_ptr = ragged(lefts)
    right_xyz, right_ptr = ragged(rights)
    for name, arr in (("left_lane_boundary", left_xyz), ("right_lane_boundary", right_xyz)):
        if not np.isfinite(arr).all():
            raise SceneError(path, f"non-finite coordinates in a {name}")
        if arr.size and np.abs(arr[:, :2]).max() > COORD_LIMIT:
            raise SceneError(path, f"coordinates beyond {COORD_LIMIT:.0e} m in a {name}")
    return MapArrays(
        path=str(path),
        lane_id=lane_id,
        lane_type=np.asarray([_enum_index(path, ln, "lane_type", LANE_TYPES) for ln in lanes]),
        is_intersection=np.asarray([bool(ln.get("is_intersection", False)) for ln in lanes]),
        left_mark=np.asarray([_enum_index(path, ln, "left_lane_mark_type", LANE_MARK_TYPES) for ln in lanes]),
        right_mark=np.asarray([_enum_index(path, ln, "right_lane_mark_type", LANE_MARK_TYPES) for ln in lanes]),
        left_xyz=left_xyz, left_ptr=left_ptr, right_xyz=right_xyz, right_ptr=right_ptr,
        successor=successor,
        left_neighbor=neighbor("left_neighbor_id"),
        right_neighbor=neighbor("right_neighbor_id"),
    )


def interp_arc_ragged(points: np.ndarray, ptr: np.ndarray, num: int) -> np.ndarray:
    """``num`` points equally spaced in arc length along each of many polylines.

    The vectorized counterpart of ``av2.geometry.interpolate.interp_arc``
    (same chordal parameterization and end handling), applied to all
    polylines ``points[ptr[s]:ptr[s+1]]`` at once. Returns ``[S, num, D]``.
    """
    num_lines = len(ptr) - 1
    counts = np.diff(ptr)
    line = np.repeat(np.arange(num_lines), counts)
    chord = np.linalg.norm(np.diff(points, axis=0), axis=-1)
    chord = np.where(line[1:] == line[:-1], chord, 0.0)
    cum = np.concatenate([[0.0], np.cumsum(chord)])
    start = cum[ptr[:-1]]
    total = cum[ptr[1:] - 1] - start
    if (total <= 0).any():
        raise ValueError(f"polylines {np.flatnonzero(total <= 0)[:5].tolist()} have zero length")
    arc = (cum - start[line]) / total[line]                # normalized, per point
    eq = np.linspace(0.0, 1.0, num)
    # Polyline s occupies keys [2s, 2s + 1]: one searchsorted serves all lines.
    target = 2.0 * np.arange(num_lines)[:, None] + eq[None, :]
    tbin = np.searchsorted(2.0 * line + arc, target.ravel(), side="right").reshape(num_lines, num)
    tbin -= ptr[:-1, None]
    n = counts[:, None]
    tbin = np.where((tbin <= 0) | (eq <= 0), 1, tbin)
    tbin = np.where((tbin >= n) | (eq >= 1), n - 1, tbin)
    lo = ptr[:-1, None] + tbin - 1
    seg = chord[lo] / total[:, None]
    s = np.divide(eq[None, :] - arc[lo], seg, out=np.zeros_like(seg), where=seg > 0)
    return points[lo] + (points[lo + 1] - points[lo]) * s[..., None]


def lane_centerlines(lanes: MapArrays, num_points: int = 10) -> np.ndarray:
    """Centerlines ``[S, num_points, 2]`` as av2's ``get_lane_segment_centerline``.

    av2 defines a lane's centerline as the mean of its two boundaries, each
    resampled to ``num_points`` points equally spaced in 3D arc length.
    """
    try:
        left = interp_arc_ragged(lanes.left_xyz, lanes.left_ptr, num_points)
        right = interp_arc_ragged(lanes.right_xyz, lanes.right_ptr, num_points)
    except ValueError as exc:
        raise SceneError(lanes.path, f"degenerate lane boundary: {exc}") from None
    return 0.5 * (left[..., :2] + right[..., :2])
