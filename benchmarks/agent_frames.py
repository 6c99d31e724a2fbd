"""How stable the agent frames are on real scenes: the heading rule's window against tracker jitter.

    python benchmarks/agent_frames.py ../shared/data/av2 ../shared/data/av2-more --out benchmarks/results/agent_frames.json

For every agent observed at the current step of every scene under the given roots (folders of
scenario folders), it takes the heading each ``heading_window`` gives (``data.decompose.agent_headings``)
and compares it with the recorded heading, for the agents that stand still (their observed
positions of the last second and their future stay within ``STILL`` metres of the current one):
their frame should follow the recorded heading, not their jitter. It also reports, for moving
agents, how far each window's heading lies from the direction of their next second of motion.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from common import machine, print_table, write_json

from ffinet_pyg.data.av2_reader import find_scenario_files, read_scenario
from ffinet_pyg.data.decompose import agent_headings, wrap_angle

STILL = 0.5          # m
WINDOWS = (1, 2, 5, 10, 20)
T = 50


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("roots", nargs="+")
    parser.add_argument("--min-step", type=float, default=0.05, help="heading_min_step (m a step)")
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    scenes = sorted(p for r in args.roots for p in Path(r).iterdir() if p.is_dir())
    still_err = {w: [] for w in WINDOWS}
    move_err = {w: [] for w in WINDOWS}
    for folder in scenes:
        scen = read_scenario(find_scenario_files(folder)[0])
        keep = scen.valid[:, T - 1]
        pos, valid, rec = scen.position[keep], scen.valid[keep], scen.heading[keep]
        cur = pos[:, T - 1]
        past = np.where(valid[:, T - 11:T, None], pos[:, T - 11:T], cur[:, None])
        fut_valid = valid[:, T:T + 10]
        fut = np.where(fut_valid[..., None], pos[:, T:T + 10], cur[:, None])
        spread = np.maximum(np.linalg.norm(past - cur[:, None], axis=-1).max(1),
                            np.linalg.norm(fut - cur[:, None], axis=-1).max(1))
        still = spread < STILL
        ahead = pos[:, T + 9] - cur
        moving = valid[:, T + 9] & (np.linalg.norm(ahead, axis=-1) > 5.0)     # > 5 m/s over the next second
        motion = np.arctan2(ahead[:, 1], ahead[:, 0])
        for w in WINDOWS:
            h = agent_headings(pos, valid, rec, T - 1, args.min_step, w)
            still_err[w] += list(np.degrees(np.abs(wrap_angle(h - rec[:, T - 1])))[still])
            move_err[w] += list(np.degrees(np.abs(wrap_angle(h - motion)))[moving])
    rows, report = [], {}
    for w in WINDOWS:
        s, m = np.asarray(still_err[w]), np.asarray(move_err[w])
        report[w] = {"still_agents": len(s), "still_off_by_over_30deg": float((s > 30).mean()) if len(s) else None,
                     "still_median_deg": float(np.median(s)) if len(s) else None,
                     "moving_agents": len(m), "moving_median_deg": float(np.median(m)) if len(m) else None,
                     "moving_p90_deg": float(np.percentile(m, 90)) if len(m) else None}
        r = report[w]
        rows.append([w, r["still_agents"], f"{100 * r['still_off_by_over_30deg']:.1f} %", f"{r['still_median_deg']:.1f}",
                     r["moving_agents"], f"{r['moving_median_deg']:.1f}", f"{r['moving_p90_deg']:.1f}"])
    print_table(f"Agent frames on {len(scenes)} scenes of {', '.join(args.roots)} (heading_min_step {args.min_step} m a step)",
                ["heading_window", "still agents", "still: frame > 30° off recorded", "still: median °",
                 "moving agents", "moving: median ° off next 1 s", "p90 °"], rows)
    if args.out:
        write_json(args.out, {"machine": machine(), "roots": args.roots, "scenes": len(scenes),
                              "min_step": args.min_step, "windows": report})


if __name__ == "__main__":
    main()
