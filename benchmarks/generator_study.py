"""How each generator setting changes what the simulated futures look like, beside real scenes.

``python benchmarks/generator_study.py [--jobs 2] [--per-job 150] [--real ROOT ...] [--out JSON]``

For each variant (fields of :class:`ffinet_pyg.sim.generate.GeneratorRules`: version 2's values,
one change at a time, and version 3, the defaults), simulates the same ``--jobs`` networks (the ``val`` split's first jobs, seed 0, so every
variant starts from the same networks and demand) into a temporary folder, then summarises them
with ``sim stats``' future figures (:mod:`ffinet_pyg.sim.futures`): constant velocity's and lane
following's focal FDE at 6 s, the motion-class mix, stop-and-go, lane segments a scene. The real
roots (by default the shared Argoverse 2 scenes, where present) are summarised the same way.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import machine, write_json  # noqa: E402

#: version 2's settings (``GeneratorRules`` holds version 3's as defaults)
V2 = {"map_radius": 60.0, "traffic_light_share": 1.0, "turn_ratios": None, "block_scale": 1.0}
VARIANTS = {
    "v2": V2,
    "v2 + moving focal": {**V2, "min_focal_speed": 1.0},
    "v2 + lights 1/3": {**V2, "traffic_light_share": 1 / 3},
    "v2 + sigma 0.2": {**V2, "imperfection": 0.2},
    "v2 + demand 0.5": {**V2, "demand_scale": 0.5},
    "v2 + map 30 m": {**V2, "map_radius": 30.0},
    "v2 + turn ratios 20/70/10": {**V2, "turn_ratios": (20, 70, 10)},
    "v2 + blocks 2x": {**V2, "block_scale": 2.0},
    "v3": {},
}
REAL = ("../shared/data/av2", "../shared/data/av2-more")


def _job(args):
    from ffinet_pyg.sim.generate import run_job

    out, job, count, rules = args
    return run_job(out, "val", job, 0, count, rules).written


def study(name, rules, jobs, per_job, workdir: Path):
    from ffinet_pyg.sim.stats import dataset_stats

    out = workdir / name.replace(" ", "_").replace("/", "-")
    with mp.get_context("fork").Pool(min(jobs, 2)) as pool:
        written = sum(pool.map(_job, [(str(out), j, per_job, rules) for j in range(jobs)]))
    stats = dataset_stats(out / "val")
    return {"rules": rules, "written": written, "stats": stats}


def row(name, stats):
    f = stats["futures"].get("focal")
    s = stats["futures"].get("scored")
    m = f["motion"]
    return {"variant": name, "scenes": stats["scenes"], "focal": f["agents"],
            "focal CV FDE": f["cv_fde"]["mean"], "focal LF FDE": f["lf_fde"]["mean"],
            "scored CV FDE": s["cv_fde"]["mean"] if s else float("nan"),
            "stop&go": f["stop_and_go_share"], "focal speed": f["speed"]["median"],
            **{f"{k} %": 100 * m[k]["share"] for k in m},
            "lanes/scene": stats["lanes_per_scene"]["mean"],
            **_approach_cells(stats.get("junction_approach"))}


def _approach_cells(a):
    """Fast vehicles (every vehicle with a full future, > 6 m/s) with an intersection ahead, and the
    share of them, and of the rest, that brake (``ffinet_pyg.sim.futures.junction_approaches``)."""
    if not a:
        return {"fast+junction": 0, "brake at junction %": float("nan"), "brake elsewhere %": float("nan")}
    pct = lambda k: float("nan") if a[k]["brake_share"] is None else 100 * a[k]["brake_share"]  # noqa: E731
    return {"fast+junction": a["junction_ahead"]["n"], "brake at junction %": pct("junction_ahead"),
            "brake elsewhere %": pct("no_junction_ahead")}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--per-job", type=int, default=150)
    ap.add_argument("--variants", nargs="*", default=None, help=f"of {list(VARIANTS)} (default: all)")
    ap.add_argument("--extra", nargs="*", default=[],
                    help='more variants, each as JSON over the defaults (the current version), e.g. \'{"map_radius": 30}\'')
    ap.add_argument("--real", nargs="*", default=[r for r in REAL if Path(r).is_dir()])
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    from ffinet_pyg.sim.stats import dataset_stats

    variants = {k: VARIANTS[k] for k in (VARIANTS if args.variants is None else args.variants)}
    for extra in args.extra:
        variants["defaults + " + extra] = json.loads(extra)
    rows, results = [], {}
    with tempfile.TemporaryDirectory(prefix="ffinet-genstudy-") as tmp:
        for name, rules in variants.items():
            r = study(name, rules, args.jobs, args.per_job, Path(tmp))
            results[name] = {"rules": rules, "written": r["written"], "futures": r["stats"]["futures"],
                             "lanes_per_scene": r["stats"]["lanes_per_scene"],
                             "junction_approach": r["stats"]["junction_approach"]}
            rows.append(row(name, r["stats"]))
            print(rows[-1], flush=True)
    for root in args.real:
        st = dataset_stats(Path(root))
        results[f"real {root}"] = {"futures": st["futures"], "lanes_per_scene": st["lanes_per_scene"],
                                   "junction_approach": st["junction_approach"]}
        rows.append(row(f"real {Path(root).name}", st))
    keys = list(rows[0])
    widths = {k: max(len(k), 8) for k in keys}
    print("  ".join(k.rjust(widths[k]) if i else k.ljust(24) for i, k in enumerate(keys)))
    for r in rows:
        print("  ".join((f"{r[k]:.2f}" if isinstance(r[k], float) else str(r[k])).rjust(widths[k]) if i
                        else str(r[k]).ljust(24) for i, k in enumerate(keys)))
    if args.out:
        write_json(args.out, {"machine": machine(), "command": " ".join(["python", *sys.argv]),
                              "jobs": args.jobs, "per_job": args.per_job,
                              "variants": results, "table": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
