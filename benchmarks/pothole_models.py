"""The multi-phase pothole model (thesis ch. 2) against the simulator's tyre-enveloping model over
many pothole sizes and speeds (the thesis compared three cases with FTire and asked for ~1,000
runs, Remark 2.1). Random potholes: length 0.1–1.2 m, depth 0.02–0.10 m, rear edge −0.02…+0.03 m
relative to the front one, speed 5–25 m/s; per run the peaks and RMS differences of body vertical
acceleration, wheel speed and longitudinal force over the crossing (onboard.pothole.compare).
Prints their statistics and writes plots of the thesis's three cases (Figs. 2.9–2.11) and of the
differences (docs/figures/pothole-*.png).

Run: python benchmarks/pothole_models.py [--runs 1000] [--workers 2]
"""
from __future__ import annotations

import argparse
import logging
from multiprocessing import Pool
from pathlib import Path

import numpy as np
from tqdm import tqdm

from onboard.pothole.compare import compare
from onboard.pothole.geometry import Pothole

MPH = 0.44704


def one(args):
    seed, = args
    rng = np.random.default_rng(seed)
    L, h = float(rng.uniform(0.1, 1.2)), float(rng.uniform(0.02, 0.10))
    r = float(rng.uniform(max(-0.02, -h), 0.03))
    v = float(rng.uniform(5.0, 25.0))
    d, tr, _ = compare(Pothole(0.0, L, h, r), v)
    return (L, h, r, v, d.az_peak_mp, d.az_peak_env, d.az_rms_diff, d.omega_dev_mp, d.fx_peak_mp, d.fx_peak_env,
            d.fx_rms_diff, "-".join(map(str, d.sequence)))


def plot_cases(out_dir: Path) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    files = []
    for k, (L, r, v) in enumerate([(0.25, 0.05, 30 * MPH), (0.15, 0.0, 30 * MPH), (0.25, 0.0, 40 * MPH)], start=9):
        p = Pothole(0.0, L, 0.10, r)
        d, tr, env = compare(p, v)
        n = min(len(tr.t), len(env.t))
        x = tr.y[:n, 3]
        sel = (x > -0.4) & (x < L + 1.0)
        fig, ax = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
        ax[0].plot(x[sel], tr.az[:n][sel], label="multi-phase"); ax[0].plot(x[sel], env.az[:n][sel], "--", label="enveloping")
        ax[0].set_ylabel("body a_z (m/s²)"); ax[0].legend(fontsize=8)
        ax[1].plot(x[sel], tr.y[:n, 11][sel]); ax[1].plot(x[sel], env.omega[:n][sel], "--"); ax[1].set_ylabel("ω (rad/s)")
        ax[2].plot(x[sel], tr.fx[:n][sel] - np.median(tr.fx[:50])); ax[2].plot(x[sel], env.fx[:n][sel], "--")
        ax[2].set_ylabel("F_x (N)"); ax[2].set_xlabel("wheel centre position (m; front edge at 0)")
        for s_t, a, b in tr.switches:
            xs = float(np.interp(s_t, tr.t, tr.y[:, 3]))
            for a_ in ax:
                a_.axvline(xs, color="grey", lw=0.6, ls=":")
        ax[0].set_title(f"Fig. 2.{k}-style: l = {L} m, r = {r} m, v = {v / MPH:.0f} mph; modes {d.sequence}")
        fig.tight_layout()
        f = out_dir / f"pothole-fig2-{k}.png"
        fig.savefig(f, dpi=110); plt.close(fig)
        files.append(f)
    return files


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=1000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="docs/figures")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    with Pool(args.workers) as pool:
        rows = list(tqdm(pool.imap(one, [(s,) for s in range(args.runs)], chunksize=4), total=args.runs, desc="runs"))
    A = np.array([r[:11] for r in rows], float)
    seqs = [r[11] for r in rows]
    L, h, r, v, azm, aze, azd, omd, fxm, fxe, fxd = A.T
    def q(a):
        return f"{np.median(a):9.2f} {np.percentile(a, 10):9.2f} {np.percentile(a, 90):9.2f}"
    print(f"\n{args.runs} runs: multi-phase vs tyre-enveloping (median, 10th, 90th percentile)")
    print(f"{'':<44}{'median':>9} {'p10':>9} {'p90':>9}")
    print(f"{'peak |a_z|, multi-phase (m/s²)':<44}{q(azm)}")
    print(f"{'peak |a_z|, enveloping (m/s²)':<44}{q(aze)}")
    print(f"{'ratio of peaks a_z (multi-phase/enveloping)':<44}{q(azm / np.maximum(aze, 1e-6))}")
    print(f"{'RMS difference a_z over the crossing (m/s²)':<44}{q(azd)}")
    print(f"{'largest wheel-speed change, multi-phase (rad/s)':<44}{q(omd)}")
    print(f"{'peak |F_x|, multi-phase (N)':<44}{q(fxm)}")
    print(f"{'peak |F_x|, enveloping (N)':<44}{q(fxe)}")
    print(f"{'RMS difference F_x over the crossing (N)':<44}{q(fxd)}")
    from collections import Counter
    print("mode sequences:", dict(Counter(seqs).most_common()))
    corr = np.corrcoef(azm, aze)[0, 1]
    print(f"correlation of the a_z peaks across runs: {corr:.3f}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    sc = ax[0].scatter(aze, azm, c=v, s=6, cmap="viridis"); ax[0].plot([0, aze.max()], [0, aze.max()], "k:", lw=0.8)
    ax[0].set_xlabel("peak |a_z|, enveloping (m/s²)"); ax[0].set_ylabel("peak |a_z|, multi-phase (m/s²)")
    fig.colorbar(sc, ax=ax[0], label="speed (m/s)")
    ax[1].scatter(fxe, fxm, c=L, s=6, cmap="plasma"); ax[1].plot([0, fxe.max()], [0, fxe.max()], "k:", lw=0.8)
    ax[1].set_xlabel("peak |F_x|, enveloping (N)"); ax[1].set_ylabel("peak |F_x|, multi-phase (N)")
    fig.suptitle(f"{args.runs} random potholes and speeds"); fig.tight_layout()
    fig.savefig(out / "pothole-compare.png", dpi=110); plt.close(fig)
    files = plot_cases(out)
    print("wrote", ", ".join(str(f) for f in [out / "pothole-compare.png", *files]))


if __name__ == "__main__":
    main()
