"""Checkpoints and the baselines on real scenes re-cut at earlier current steps (``ffinet_pyg.recut``):
four windows a real scenario instead of one, so a verdict on real traffic rests on about four times as
many agent futures (still the same few scenes: the windows overlap, see ``ffinet_pyg.data.recut``).

    python benchmarks/real_windows.py --checkpoint v10=runs/a/run/best.pt --checkpoint v10=runs/b/run/best.pt \\
        --checkpoint ramp=runs/c/run/best.pt --roots ../shared/data/av2 ../shared/data/av2-more \\
        --out benchmarks/results/real_windows.json

``--checkpoint TAG=PATH`` (repeat; a bare PATH is its own tag): checkpoints sharing a tag are seeds of
one setting, and the table gives their mean. Every figure is minFDE (m) at the last future step each
agent is seen (K = 1: the decoded first-ranked mode; K = 6: the best of six): the focal agents, every
agent with a future, the moving ones among them, the pedestrians. The baselines (constant velocity,
lane following, six lane paths) run on the same windows, with the first checkpoint's graph config.
``--current-steps`` picks the windows (default 19 29 39 49: 2-5 s of history; 49 is the source's own).
The windows are written to a temporary folder, or to ``--windows DIR`` (kept).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from collections import OrderedDict
from pathlib import Path
from typing import Dict, List

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import machine, print_table, write_json  # noqa: E402

#: (column, group of GroupBreakdown or "focal" of ForecastMetrics, metric)
COLUMNS = (("focal K1", "focal", "minFDE_k1"), ("focal K6", "focal", "minFDE_k6"),
           ("all K1", "all", "minFDE_k1"), ("all K6", "all", "minFDE_k6"),
           ("moving K1", "moving", "minFDE_k1"), ("pedestrians K1", "type:pedestrian", "minFDE_k1"),
           ("vehicles K1", "type:vehicle", "minFDE_k1"))


def write_windows(roots: List[str], out: Path, steps: List[int]) -> Dict[int, Path]:
    """``{current step: folder of its re-cut windows}`` under ``out``."""
    from ffinet_pyg.main import write_real_windows

    folders = {c: out / f"c{c:02d}" for c in steps}
    for c, folder in folders.items():
        write_real_windows(roots, folder, [c], overwrite=True)
    return folders


@torch.no_grad()
def score(models: Dict[str, torch.nn.Module], cfg, folder: Path) -> Dict[str, Dict]:
    """``{name: {"metrics", "groups"}}`` of every model over the windows in ``folder``."""
    from torch_geometric.loader import DataLoader

    from ffinet_pyg.data import AV2Dataset
    from ffinet_pyg.evaluate import resolve_split
    from ffinet_pyg.metrics import ForecastMetrics, GroupBreakdown
    from ffinet_pyg.model import decode

    root, split = resolve_split(str(folder), "val")
    ds = AV2Dataset(root, split, config=cfg, workers=1, progress=False)
    acc = {n: (ForecastMetrics(), GroupBreakdown()) for n in models}
    for batch in DataLoader(ds, batch_size=8):
        for name, model in models.items():
            out = decode(model, model(batch).float())
            for m in acc[name]:
                m.update(out.traj, out.prob, batch)
    return {n: {"metrics": fm.compute(), "groups": gb.compute(), "counts": dict(gb.counts)}
            for n, (fm, gb) in acc.items()}


def row_values(res: Dict) -> List[float]:
    vals = []
    for _, group, key in COLUMNS:
        src = res["metrics"] if group == "focal" else res["groups"].get(group, {})
        vals.append(float(src.get(key, float("nan"))))
    return vals


def main(argv=None) -> int:
    from ffinet_pyg.baselines import BASELINE_TITLES, make_baseline
    from ffinet_pyg.evaluate import model_from_checkpoint

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", action="append", required=True, metavar="[TAG=]PATH")
    ap.add_argument("--roots", nargs="+", required=True, help="real scenario folders, or folders of them")
    ap.add_argument("--current-steps", type=int, nargs="+", default=[19, 29, 39, 49])
    ap.add_argument("--windows", default=None, help="write the re-cut windows here (default: a temporary folder)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    torch.set_num_threads(min(2, torch.get_num_threads()))
    runs = [(c.split("=", 1) if "=" in c else (c, c)) for c in args.checkpoint]
    with tempfile.TemporaryDirectory(prefix="ffinet-windows-") as tmp:
        folders = write_windows(args.roots, Path(args.windows or tmp), sorted(set(args.current_steps)))
        per_run: Dict[str, Dict[int, Dict]] = OrderedDict()
        base_cfg = None
        for tag, path in runs:
            model, cfg, _ = model_from_checkpoint(path, torch.device("cpu"))
            base_cfg = base_cfg or cfg
            per_run[f"{tag}={path}"] = {c: score({"model": model}, cfg, f)["model"] for c, f in folders.items()}
        baselines = {BASELINE_TITLES[n]: make_baseline(n, base_cfg) for n in BASELINE_TITLES}
        per_base = {c: score(baselines, base_cfg, f) for c, f in folders.items()}

    # one row a setting (the mean of its seeds) and a baseline, for every window and all windows pooled
    def pooled(results_by_cut: Dict[int, Dict]) -> List[float]:
        """Agent-weighted mean over the windows of each column."""
        out = []
        for i, (_, group, _) in enumerate(COLUMNS):
            num = den = 0.0
            for c, res in results_by_cut.items():
                n = (res["metrics"].get("num_scenarios", 0) if group == "focal"
                     else res["counts"].get(group, 0))
                v = row_values(res)[i]
                if n and v == v:
                    num, den = num + v * n, den + n
            out.append(num / den if den else float("nan"))
        return out

    tags = list(OrderedDict.fromkeys(t for t, _ in runs))
    table: Dict[str, Dict[str, List[float]]] = OrderedDict()
    for tag in tags:
        mine = [r for k, r in per_run.items() if k.split("=", 1)[0] == tag]
        rows = {f"c{c:02d}": [sum(row_values(r[c])[i] for r in mine) / len(mine) for i in range(len(COLUMNS))]
                for c in folders}
        pools = [pooled(r) for r in mine]
        rows["pooled"] = [sum(p[i] for p in pools) / len(pools) for i in range(len(COLUMNS))]
        table[f"{tag} (x{len(mine)})"] = rows
    for name in baselines:
        rows = {f"c{c:02d}": row_values(per_base[c][name]) for c in folders}
        rows["pooled"] = pooled({c: per_base[c][name] for c in folders})
        table[name] = rows
    header = ["setting / baseline"] + [c for c, _, _ in COLUMNS]
    for window in [f"c{c:02d}" for c in folders] + ["pooled"]:
        counts = (f"{sum(int(per_base[c][next(iter(baselines))]['metrics'].get('num_scenarios', 0)) for c in folders)} focal"
                  if window == "pooled" else "")
        print_table(f"real windows {window} {counts}: minFDE (m), K = 1 first-ranked, K = 6 best of six",
                    header, [[name] + rows[window] for name, rows in table.items()])
    counts = {f"c{c:02d}": per_base[c][next(iter(baselines))]["counts"] for c in folders}
    print("\nagents with a future, by window: " + "; ".join(f"{w} {d.get('all', 0)} ({d.get('type:pedestrian', 0)} "
                                                             f"pedestrians)" for w, d in counts.items()))
    if args.out:
        write_json(args.out, {"machine": machine(), "roots": args.roots, "current_steps": sorted(folders),
                              "columns": [c for c, _, _ in COLUMNS], "table": table, "counts": counts,
                              "runs": {k: {f"c{c:02d}": row_values(v) for c, v in r.items()} for k, r in per_run.items()}})
    return 0


if __name__ == "__main__":
    sys.exit(main())
