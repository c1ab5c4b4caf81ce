"""Table 6.2 on real data: crash-frequency models on the HSIS Washington segments
(../shared/data/hsis-washington, 507 primary-road segments × 2016–2018), 70/30 splits by
segment (a segment's years stay together), repeated over ``--splits`` seeds; held-out RMSE
(the thesis's measure, per segment-year), MAE and mean Poisson deviance (the count-data
measure), mean ± sd over the splits. The best model is the one with the least mean held-out
deviance; ``--write`` refits the shipped map model (gateway/routing/defaults/spf.json: the
best log-link count model, refitted on all the data) and its severity shares.

Run: python benchmarks/crash_models.py [--splits 10] [--write]
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

from gateway.routing.crashmodels import NegBinGLM, PoissonGLM, all_models, evaluate
from gateway.routing.hsis import load_hsis
from gateway.routing.risk import SPF_PATH

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "hsis-washington" / "washington_roads.csv"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default=str(DATA))
    ap.add_argument("--splits", type=int, default=10)
    ap.add_argument("--write", action="store_true")
    args = ap.parse_args()
    if not Path(args.data).is_file():
        raise SystemExit(f"HSIS data not found at {args.data} (../shared/data/hsis-washington)")
    d = load_hsis(args.data)
    res: dict[str, list] = {}
    for seed in tqdm(range(args.splits), desc="splits"):
        tr, te = d.split(0.3, seed)
        for r in evaluate(all_models(), d.X[tr], d.total[tr], d.X[te], d.total[te]):
            res.setdefault(r["model"], []).append(r)
    print(f"\nHSIS Washington: {len(d.total)} segment-years, {len(np.unique(d.segment))} segments, "
          f"mean {d.total.mean():.3f} crashes per segment-year; {args.splits} splits 70/30 by segment")
    print(f"{'model':<60}{'RMSE':>16}{'MAE':>16}{'Poisson dev.':>16}")
    best, best_dev = None, np.inf
    for name, rs in res.items():
        m = {k: (np.mean([r[k] for r in rs]), np.std([r[k] for r in rs])) for k in ("rmse", "mae", "deviance")}
        print(f"{name:<60}" + "".join(f"{m[k][0]:>9.4f} ± {m[k][1]:.3f}" for k in ("rmse", "mae", "deviance")))
        if m["deviance"][0] < best_dev:
            best, best_dev = name, m["deviance"][0]
    rm = {n: np.mean([r["rmse"] for r in rs]) for n, rs in res.items()}
    print(f"\nbest by held-out deviance: {best}; by held-out RMSE: {min(rm, key=rm.get)}")
    print(f"severity shares (fatal, injury, PDO): {np.round(d.severity_shares(), 4).tolist()}")
    if args.write:
        model = NegBinGLM() if "Negative" in best else PoissonGLM()
        model.fit(d.X, d.total)
        SPF_PATH.write_text(json.dumps({"model": model.name, "features": ["lnaadt", "lnlength_mi", "speed50", "ShouldWidth04"],
                                        "beta": [round(float(b), 6) for b in model.beta],
                                        "alpha": round(float(getattr(model, "alpha", 0.0)), 6),
                                        "severity_shares": [round(float(s), 6) for s in d.severity_shares()],
                                        "source": "HSIS Washington (flexCountReg washington_roads), all 1,501 segment-years; "
                                                  "python benchmarks/crash_models.py --write"}, indent=2) + "\n")
        print(f"wrote {SPF_PATH}")


if __name__ == "__main__":
    main()
