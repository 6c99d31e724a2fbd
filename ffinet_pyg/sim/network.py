"""SUMO road networks as Argoverse 2 map archives.

:func:`generate_network` calls SUMO's ``netgenerate`` (grid, spider or random layouts with
1-3 lanes a direction, traffic lights, sidewalks and crossings, varied by the seed).
:func:`parse_network` reads the ``.net.xml`` into lane segments in Argoverse 2's form:

* every vehicle lane (sidewalks are left out) is cut into pieces of at most
  ``max_segment_length`` metres, as Argoverse 2's lane segments are short;
* boundaries are the SUMO lane shape offset by half its width on each side;
* successors follow SUMO's ``<connection>`` elements, through the junction-internal lanes
  (ids starting with ``:``), which become intersection lane segments;
* left / right neighbours are the adjacent lanes of the same edge (SUMO index 0 is the
  rightmost lane); lane type VEHICLE / BIKE / BUS from the lane's ``allow`` list; mark types
  dashed white between lanes of one direction, solid yellow on the left edge, solid white on
  the right, none inside junctions;
* pedestrian crossings become Argoverse 2 pedestrian crossings (two edges).

:meth:`RoadMap.crop` writes the map archive of one scenario: the lane segments and crossings
that reach into a box around its tracks.
"""

from __future__ import annotations

import math
import shutil
import subprocess
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Sequence

import numpy as np

DEFAULT_WIDTH = 3.2
LAYOUTS = ("grid", "spider", "rand")


def sumo_home() -> Path:
    try:
        import sumo
    except ImportError:
        raise RuntimeError("Eclipse SUMO is not installed: pip install 'ffinet-pyg[sim]' "
                           "(eclipse-sumo and libsumo from PyPI)") from None
    return Path(sumo.SUMO_HOME)


#: m/s^2: SUMO's own cap on the mean lateral acceleration through a junction
#: (``--junctions.limit-turn-speed``), which generator versions 1-7 kept
SUMO_TURN_LATERAL_ACCEL = 5.5


def _check_turn_accel(value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"turn_lateral_accel must be a positive number of m/s^2; got {value!r}")


#: SUMO's traffic-light control types (``--tls.default-type``) a network may be generated with
TLS_TYPES = ("static", "actuated", "delay_based")


def generate_network(out: Path, rng: np.random.Generator, block_scale: float = 1.0,
                     layout_weights: Optional[Sequence[float]] = None,
                     speed_limits: Sequence[float] = (11.0, 16.7),
                     tls_guess_threshold: float = 250 / 3.6,
                     turn_lateral_accel: float = SUMO_TURN_LATERAL_ACCEL,
                     tls_type: str = "static") -> Dict:
    """Run ``netgenerate`` with a layout drawn from ``rng``; returns what was chosen.
    ``block_scale`` multiplies the distances between junctions (grid spacing 80-160 m, random
    networks' 60-160 m edges, spider rings 60-110 m apart at 1); ``layout_weights`` are the relative
    chances of :data:`LAYOUTS` (None: equal, one uniform draw, as generator versions 1-3 drew it);
    ``speed_limits`` (m/s) bound the network's speed limit, drawn uniformly once per network (the
    default is versions 1-4's; ``generate.GeneratorRules`` holds the current version's);
    ``netgenerate`` puts a traffic light on a junction whose incoming lanes' speed limits sum to at
    least ``tls_guess_threshold`` m/s (SUMO's default, 250 km/h), so lower limits also mean fewer lights;
    ``turn_lateral_accel`` (m/s^2) caps each connection's speed through a junction so that its mean
    lateral acceleration stays below it (``--junctions.limit-turn-speed``; SUMO's default 5.5);
    ``tls_type`` is the lights' control (``--tls.default-type``): ``static``, SUMO's default, a fixed
    cycle; ``actuated``, green extended while detectors see vehicles arrive, as most signals of US
    arterials run; ``delay_based``, the same by the delay of approaching vehicles."""
    lo, hi = (float(v) for v in speed_limits)
    if tls_type not in TLS_TYPES:
        raise ValueError(f"tls_type must be one of {TLS_TYPES}; got {tls_type!r}")
    if not tls_guess_threshold > 0:
        raise ValueError(f"tls_guess_threshold must be positive m/s; got {tls_guess_threshold!r}")
    _check_turn_accel(turn_lateral_accel)
    if not 0 < lo <= hi:
        raise ValueError(f"speed_limits must be (low, high) m/s with 0 < low <= high; got {tuple(speed_limits)!r}")
    if layout_weights is None:
        layout = LAYOUTS[int(rng.integers(len(LAYOUTS)))]
    else:
        w = np.asarray(layout_weights, dtype=np.float64)
        if w.shape != (len(LAYOUTS),) or (w < 0).any() or w.sum() <= 0:
            raise ValueError(f"layout_weights must be {len(LAYOUTS)} non-negative numbers for {LAYOUTS}, "
                             f"not all zero; got {layout_weights!r}")
        layout = LAYOUTS[int(np.searchsorted(np.cumsum(w / w.sum()), rng.random(), side="right").clip(0, len(w) - 1))]
    lanes = int(rng.integers(1, 4))
    width = float(rng.uniform(2.8, 3.8))          # urban lane widths (SUMO's default is 3.2 m)
    args = [str(sumo_home() / "bin" / "netgenerate"), f"--{layout}", "--default.lanenumber", str(lanes),
            "--default.lanewidth", f"{width:.2f}",
            "--sidewalks.guess", "true", "--sidewalks.guess.max-speed", "20", "--crossings.guess", "true",
            "--tls.guess", "true", "--tls.guess.threshold", f"{tls_guess_threshold:.2f}",
            "--seed", str(int(rng.integers(1 << 30))), "--no-turnarounds", "true",
            "--junctions.limit-turn-speed", f"{turn_lateral_accel:.2f}", "-o", str(out)]
    if tls_type != "static":                     # versions 1-8 left SUMO's default in place
        args[-2:-2] = ["--tls.default-type", tls_type]
    speed = float(rng.uniform(lo, hi))           # drawn after the seed, as versions 1-4 drew it
    args += ["--default.speed", f"{speed:.2f}"]
    if layout == "grid":
        n = int(rng.integers(3, 6))
        args += ["--grid.number", str(n), "--grid.length", f"{rng.uniform(80, 160) * block_scale:.1f}"]
    elif layout == "spider":
        args += ["--spider.arm-number", str(int(rng.integers(4, 8))), "--spider.circle-number",
                 str(int(rng.integers(2, 4))), "--spider.space-radius", f"{rng.uniform(60, 110) * block_scale:.1f}",
                 "--spider.omit-center", "true"]
    else:
        args += ["--rand.iterations", str(int(rng.integers(40, 90))), "--rand.min-distance", f"{60 * block_scale:.0f}",
                 "--rand.max-distance", f"{160 * block_scale:.0f}", "--rand.connectivity", "0.9"]
    res = subprocess.run(args, capture_output=True, text=True)
    if res.returncode != 0 or not out.exists():
        raise RuntimeError(f"netgenerate failed: {res.stderr.strip()[-500:]}")
    return {"layout": layout, "lanes_per_direction": lanes, "lane_width": round(width, 2),
            "speed_limit": round(speed, 2)}


def bend_network(net: Path, rng: np.random.Generator, workdir: Path,
                 turn_lateral_accel: float = SUMO_TURN_LATERAL_ACCEL) -> Dict:
    r"""Curve a ``netgenerate`` network's straight roads in place: a smooth warp of the plane,
    :math:`(x, y) \mapsto (x + A \sin(k y + \phi_1),\; y + A \sin(k x + \phi_2))`, applied to
    its nodes and to every edge densified to 10 m points, then ``netconvert`` rebuilds lengths,
    junction shapes and internal lanes from the plain XML, so SUMO drives the curves itself. The
    warp is a diffeomorphism (:math:`A k \le 0.25 < 1`): topology, connections and traffic
    lights are kept. With wavelengths of 250-600 m and amplitudes up to 25 m, straight roads
    become curves of a few hundred metres' radius; grid streets stop being parallel. Returns what
    was drawn; on a netconvert failure the network stays straight (``"bent": False``). The rebuilt
    internal lanes take ``turn_lateral_accel`` as :func:`generate_network` does."""
    _check_turn_accel(turn_lateral_accel)
    wavelength = float(rng.uniform(250.0, 600.0))
    k = 2 * math.pi / wavelength
    amp = float(rng.uniform(0.3, 1.0)) * 0.25 / k
    phase = rng.uniform(0, 2 * math.pi, 2)
    info = {"bent": False, "bend_amplitude": round(amp, 1), "bend_wavelength": round(wavelength, 1)}
    prefix = workdir / "plain"
    conv = str(sumo_home() / "bin" / "netconvert")
    res = subprocess.run([conv, "-s", str(net), "--plain-output-prefix", str(prefix)], capture_output=True, text=True)
    if res.returncode != 0:
        return info

    def warp(xy: np.ndarray) -> np.ndarray:
        return np.stack([xy[:, 0] + amp * np.sin(k * xy[:, 1] + phase[0]),
                         xy[:, 1] + amp * np.sin(k * xy[:, 0] + phase[1])], -1)

    nodes_file, edges_file = Path(f"{prefix}.nod.xml"), Path(f"{prefix}.edg.xml")
    ntree = ET.parse(nodes_file)
    node_xy = {}
    for node in ntree.getroot().iter("node"):
        xy = np.array([[float(node.get("x")), float(node.get("y"))]])
        node_xy[node.get("id")] = xy[0]
        w = warp(xy)[0]
        node.set("x", f"{w[0]:.2f}")
        node.set("y", f"{w[1]:.2f}")
        if node.get("shape"):
            node.attrib.pop("shape")          # rebuilt by netconvert
    etree = ET.parse(edges_file)
    for edge in etree.getroot().iter("edge"):
        line = _shape(edge.get("shape")) if edge.get("shape") else np.stack([node_xy[edge.get("from")],
                                                                               node_xy[edge.get("to")]])
        dense = []
        for a, b in zip(line[:-1], line[1:]):
            n = max(1, int(math.ceil(np.linalg.norm(b - a) / 10.0)))
            dense.append(a + (b - a) * np.linspace(0, 1, n, endpoint=False)[:, None])
        dense = warp(np.concatenate(dense + [line[-1:]]))
        edge.set("shape", " ".join(f"{x:.2f},{y:.2f}" for x, y in dense))
        for lane in edge.iter("lane"):
            lane.attrib.pop("shape", None)
    ntree.write(nodes_file)
    etree.write(edges_file)
    args = [conv, "--node-files", str(nodes_file), "--edge-files", str(edges_file),
            "--junctions.limit-turn-speed", f"{turn_lateral_accel:.2f}", "-o", str(net)]
    for kind, flag in (("con", "--connection-files"), ("tll", "--tllogic-files"), ("typ", "--type-files")):
        f = Path(f"{prefix}.{kind}.xml")
        if f.exists():
            args += [flag, str(f)]
    backup = net.with_suffix(".straight.xml")
    net.replace(backup)
    res = subprocess.run(args, capture_output=True, text=True)
    if res.returncode != 0 or not net.exists():
        backup.replace(net)
        return info
    info["bent"] = True
    return info


def thin_traffic_lights(net: Path, rng: np.random.Generator, keep: float,
                        turn_lateral_accel: float = SUMO_TURN_LATERAL_ACCEL) -> Dict:
    """Turn a random ``1 - keep`` of the network's signalised junctions into priority junctions:
    ``netgenerate --tls.guess`` signals every busy junction, while real cities leave many to right
    of way. A node patch file (``netconvert -s NET -n PATCH``) retypes them; ``--tls.unset`` does
    nothing to the lights of a loaded network. Returns the counts; on a netconvert failure the
    network keeps every light. The rebuilt junctions take ``turn_lateral_accel`` as
    :func:`generate_network` does."""
    _check_turn_accel(turn_lateral_accel)
    root = ET.parse(net).getroot()
    lights = sorted(j.get("id") for j in root.iter("junction") if j.get("type") == "traffic_light")
    drop = [j for j in lights if rng.random() >= keep]
    info = {"traffic_lights": len(lights), "lights_removed": 0}
    if not drop:
        return info
    backup = net.with_suffix(".lights.xml")
    shutil.copyfile(net, backup)
    patch = net.with_suffix(".unsignal.nod.xml")
    patch.write_text("<nodes>\n" + "".join(f'    <node id="{j}" type="priority"/>\n' for j in drop) + "</nodes>\n")
    res = subprocess.run([str(sumo_home() / "bin" / "netconvert"), "-s", str(backup), "-n", str(patch),
                          "--junctions.limit-turn-speed", f"{turn_lateral_accel:.2f}", "-o", str(net)],
                         capture_output=True, text=True)
    if res.returncode != 0 or not net.exists():
        shutil.copyfile(backup, net)
        return info
    info.update(traffic_lights=len(lights) - len(drop), lights_removed=len(drop))
    return info


def _shape(text: str) -> np.ndarray:
    return np.array([[float(v) for v in p.split(",")[:2]] for p in text.split()], dtype=np.float64)


def _offset(line: np.ndarray, d: float) -> np.ndarray:
    """The polyline shifted ``d`` metres to its left (negative: right), vertex normals averaged."""
    seg = np.diff(line, axis=0)
    seg /= np.linalg.norm(seg, axis=1, keepdims=True).clip(1e-9)
    normal = np.stack([-seg[:, 1], seg[:, 0]], -1)
    vert = np.concatenate([normal[:1], normal[:-1] + normal[1:], normal[-1:]], 0)
    vert /= np.linalg.norm(vert, axis=1, keepdims=True).clip(1e-9)
    return line + d * vert


def _split(line: np.ndarray, max_len: float) -> List[np.ndarray]:
    """Cut a polyline into pieces of equal arc length, at most ``max_len`` each."""
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))])
    n = max(1, int(math.ceil(s[-1] / max_len)))
    cuts = np.linspace(0.0, s[-1], n + 1)
    pieces = []
    for a, b in zip(cuts[:-1], cuts[1:]):
        inner = line[(s > a + 1e-6) & (s < b - 1e-6)]
        pa = np.array([np.interp(a, s, line[:, 0]), np.interp(a, s, line[:, 1])])
        pb = np.array([np.interp(b, s, line[:, 0]), np.interp(b, s, line[:, 1])])
        pieces.append(np.concatenate([pa[None], inner, pb[None]], 0))
    return pieces


def _lane_type(lane: ET.Element) -> Optional[str]:
    allow = set((lane.get("allow") or "").split())
    if allow and allow <= {"pedestrian"}:
        return None                      # sidewalk
    if allow and allow <= {"bicycle"}:
        return "BIKE"
    if allow and allow <= {"bus", "coach", "tram"}:
        return "BUS"
    return "VEHICLE"


@dataclass
class RoadMap:
    """All lane segments of one SUMO network, in Argoverse 2's map form."""

    segments: List[Dict] = field(default_factory=list)
    crossings: List[Dict] = field(default_factory=list)
    seg_lo: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    seg_hi: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    centerlines: List[np.ndarray] = field(default_factory=list)
    lane_of_sumo: Dict[str, List[int]] = field(default_factory=dict)   # SUMO lane id -> segment indices
    #: right boundaries of the rightmost vehicle lanes outside junctions (where vehicles park)
    kerbs: List[np.ndarray] = field(default_factory=list)

    def crop(self, lo: Sequence[float], hi: Sequence[float]) -> Dict:
        """The Argoverse 2 map archive dict of every segment reaching into the box ``[lo, hi]``."""
        lo, hi = np.asarray(lo), np.asarray(hi)
        keep = np.flatnonzero(((self.seg_hi >= lo) & (self.seg_lo <= hi)).all(1))
        lanes = {str(self.segments[k]["id"]): self.segments[k] for k in keep}
        crossings = {}
        for c in self.crossings:
            pts = np.array([[p["x"], p["y"]] for p in c["edge1"] + c["edge2"]])
            if ((pts.max(0) >= lo) & (pts.min(0) <= hi)).all():
                crossings[str(c["id"])] = c
        return {"drivable_areas": {}, "lane_segments": lanes, "pedestrian_crossings": crossings}


def _points(a: np.ndarray) -> List[Dict[str, float]]:
    return [{"x": round(float(x), 3), "y": round(float(y), 3), "z": 0.0} for x, y in a]


def parse_network(net_file: Path, max_segment_length: float = 20.0, default_width: float = DEFAULT_WIDTH) -> RoadMap:
    """Read a ``.net.xml`` into a :class:`RoadMap` (see the module docstring); ``default_width``
    is the width of lanes that carry none (``netgenerate --default.lanewidth``)."""
    root = ET.parse(net_file).getroot()
    lanes: Dict[str, Dict] = {}
    edge_lanes: Dict[str, List[str]] = {}
    crossings = []
    for edge in root.iter("edge"):
        func = edge.get("function")
        if func == "crossing":
            for lane in edge.iter("lane"):
                shape = _shape(lane.get("shape"))
                w = float(lane.get("width", default_width))
                crossings.append({"id": 900000 + len(crossings), "edge1": _points(_offset(shape, w / 2)[[0, -1]]),
                                  "edge2": _points(_offset(shape, -w / 2)[[0, -1]])})
            continue
        if func not in (None, "internal"):
            continue
        for lane in edge.iter("lane"):
            kind = _lane_type(lane)
            shape = _shape(lane.get("shape"))
            if kind is None or len(shape) < 2 or np.linalg.norm(np.diff(shape, axis=0), axis=1).sum() < 0.5:
                continue
            lanes[lane.get("id")] = {"edge": edge.get("id"), "index": int(lane.get("index")), "kind": kind,
                                     "internal": func == "internal", "shape": shape,
                                     "width": float(lane.get("width", default_width))}
            edge_lanes.setdefault(edge.get("id"), []).append(lane.get("id"))
    succ: Dict[str, List[str]] = {k: [] for k in lanes}
    for c in root.iter("connection"):
        a = f"{c.get('from')}_{c.get('fromLane')}"
        b = c.get("via") or f"{c.get('to')}_{c.get('toLane')}"
        if a in lanes and b in lanes and b not in succ[a]:
            succ[a].append(b)

    rm = RoadMap(crossings=crossings)
    next_id = 100000
    for lid, info in lanes.items():
        pieces = _split(info["shape"], max_segment_length)
        rm.lane_of_sumo[lid] = list(range(len(rm.segments), len(rm.segments) + len(pieces)))
        for piece in pieces:
            rm.segments.append({"id": next_id, "_lane": lid, "_centre": piece})
            next_id += 1
    for lid, info in lanes.items():
        idx = rm.lane_of_sumo[lid]
        same = sorted((lanes[o]["index"], o) for o in edge_lanes[info["edge"]] if o in lanes)
        order = [o for _, o in same]
        pos = order.index(lid)
        left = order[pos + 1] if not info["internal"] and pos + 1 < len(order) else None
        right = order[pos - 1] if not info["internal"] and pos > 0 else None
        for k, s in enumerate(idx):
            seg = rm.segments[s]
            piece = seg.pop("_centre")
            seg.pop("_lane")
            w = info["width"]

            def neighbour(other):
                if other is None:
                    return None
                o = rm.lane_of_sumo[other]
                return rm.segments[o[min(len(o) - 1, round(k * len(o) / len(idx)))]]["id"]
            nxt = [idx[k + 1]] if k + 1 < len(idx) else [rm.lane_of_sumo[b][0] for b in succ[lid]]
            seg.update({
                "centerline": _points(piece),
                "left_lane_boundary": _points(_offset(piece, w / 2)),
                "right_lane_boundary": _points(_offset(piece, -w / 2)),
                "is_intersection": info["internal"],
                "lane_type": info["kind"],
                "left_lane_mark_type": "NONE" if info["internal"] else ("DASHED_WHITE" if left else "SOLID_YELLOW"),
                "right_lane_mark_type": "NONE" if info["internal"] else ("DASHED_WHITE" if right else "SOLID_WHITE"),
                "left_neighbor_id": neighbour(left), "right_neighbor_id": neighbour(right),
                "successors": [rm.segments[n]["id"] for n in nxt], "predecessors": [],
            })
            rm.centerlines.append(piece)
            if right is None and not info["internal"] and info["kind"] == "VEHICLE":
                rm.kerbs.append(_offset(piece, -w / 2))
    by_id = {s["id"]: s for s in rm.segments}
    for s in rm.segments:
        for n in s["successors"]:
            by_id[n]["predecessors"].append(s["id"])
    pts = [np.concatenate([c, _offset(c, 2.0), _offset(c, -2.0)]) for c in rm.centerlines]
    rm.seg_lo = np.array([p.min(0) for p in pts])
    rm.seg_hi = np.array([p.max(0) for p in pts])
    return rm
