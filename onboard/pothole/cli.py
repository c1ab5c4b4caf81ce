"""``v2c2v pothole simulate|detect``: the multi-phase model and the UKF mode-confidence detector (ch. 2)."""
from __future__ import annotations

import csv
import json
import logging
from pathlib import Path

import numpy as np

from onboard.errors import LogFormatError

log = logging.getLogger(__name__)


def _wheel(args):
    from onboard.pothole.multiphase import WheelParams
    if args.vehicle:
        from onboard.vehicle import load_vehicle
        return WheelParams.from_vehicle(load_vehicle(args.vehicle))
    return WheelParams()


def cmd_simulate(args) -> int:
    from onboard.pothole.geometry import Pothole, geometry
    from onboard.pothole.multiphase import simulate
    p = _wheel(args)
    pot = Pothole(0.0, args.diameter, args.depth, args.edge_diff)
    g = geometry(pot, p.radius)
    tr = simulate(pot, args.speed, p)
    res = {"pothole": {"length_m": pot.length_m, "depth_m": pot.depth_m, "edge_diff_m": pot.edge_diff_m,
                       "large": g.large, "phi0_deg": round(np.degrees(g.phi0), 3), "theta0_deg": round(np.degrees(g.theta0), 3),
                       "l1_m": round(g.l1, 4), "l2_m": round(g.l2, 4), "d_m": round(g.d, 4)},
           "speed_mps": args.speed, "modes": tr.sequence,
           "switches": [{"t_s": round(t, 5), "from": a, "to": b} for t, a, b in tr.switches],
           "peak_az_mps2": round(float(np.abs(tr.az).max()), 3),
           "wheel_speed_change_rps": round(float(np.abs(tr.y[:, 11] - tr.y[0, 11]).max()), 3),
           "peak_fx_n": round(float(np.abs(tr.fx - tr.fx[0]).max()), 1),
           "hub_velocity_change_mps": round(float(tr.y[:, 8].min()), 4)}
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        dt = 1.0 / args.rate
        step = max(1, int(round(dt / (tr.t[1] - tr.t[0]))))
        with out.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["t", "vx", "az", "omega", "mode"])
            for i in range(0, len(tr.t), step):
                w.writerow([f"{tr.t[i]:.6f}", f"{tr.y[i, 6]:.6f}", f"{tr.az[i]:.6f}", f"{tr.y[i, 11]:.6f}", int(tr.mode[i])])
        res["written"] = str(out)
    if args.plot:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        fig, ax = plt.subplots(3, 1, figsize=(7, 6), sharex=True)
        ax[0].plot(tr.t, tr.az); ax[0].set_ylabel("a_z (m/s²)")
        ax[1].plot(tr.t, tr.y[:, 11]); ax[1].set_ylabel("ω (rad/s)")
        ax[2].plot(tr.t, tr.mode, drawstyle="steps-post"); ax[2].set_ylabel("mode"); ax[2].set_xlabel("t (s)")
        ax[0].set_title(f"l = {pot.length_m} m, depth {pot.depth_m} m, r = {pot.edge_diff_m} m, {args.speed} m/s")
        fig.tight_layout(); fig.savefig(args.plot, dpi=110); plt.close(fig)
        res["plot"] = args.plot
    print(json.dumps(res))
    return 0


def read_samples(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """A high-rate log: CSV with columns t, vx, az, omega (extra columns ignored)."""
    p = Path(path)
    try:
        with p.open(newline="") as fh:
            rows = list(csv.DictReader(fh))
    except OSError as exc:
        raise LogFormatError(f"{p}: {exc.strerror}") from None
    need = ("t", "vx", "az", "omega")
    if not rows or any(k not in rows[0] for k in need):
        raise LogFormatError(f"{p}: want a CSV with columns {', '.join(need)}")
    try:
        A = np.array([[float(r[k]) for k in need] for r in rows])
    except ValueError as exc:
        raise LogFormatError(f"{p}: {exc}") from None
    if not np.all(np.isfinite(A)) or np.any(np.diff(A[:, 0]) <= 0):
        raise LogFormatError(f"{p}: non-finite values or times not increasing")
    return A[:, 0], A[:, 1:]


def cmd_detect(args) -> int:
    from onboard.pothole.ukf import DetectorConfig, ModeConfidenceDetector
    t, Y = read_samples(args.log)
    rate = 1.0 / float(np.median(np.diff(t)))
    p = _wheel(args)
    det = ModeConfidenceDetector(p, float(np.median(Y[:20, 0])), DetectorConfig(rate_hz=rate))
    res = det.run(t, Y)
    print(json.dumps({"rate_hz": round(rate, 1), "intervals": len(res.modes), "mode_sequence": res.sequence,
                      "detections": [{"t_start": round(a, 4), "t_end": round(b, 4)} for a, b in res.detections]}))
    return 0


def cmd_reset_table(args) -> int:
    """Build the multi-phase reset table of a vehicle for the mode service (chapter 5)."""
    from tqdm import tqdm
    from onboard.pothole.reset import ResetTable
    from onboard.vehicle import load_vehicle
    vehicle = load_vehicle(args.vehicle)
    from onboard.pothole.multiphase import WheelParams
    bar = tqdm(total=6 * 4 * 5, desc="reset table", unit="run")
    table = ResetTable.build(WheelParams.from_vehicle(vehicle), progress=bar.update)
    bar.close()
    table.source = f"v2c2v pothole reset-table --vehicle {args.vehicle or 'default'} ({vehicle.name})"
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(table.to_json()) + "\n")
    print(json.dumps({"written": str(out), "vehicle": vehicle.name, "entries": int(table.values[..., 0].size)}))
    return 0


def add_parser(sub) -> None:
    ph = sub.add_parser("pothole", help="the chapter 2 multi-phase pothole model and UKF detector").add_subparsers(
        dest="pothole_cmd", required=True)
    s = ph.add_parser("simulate", help="a quarter car crossing one pothole: modes, peaks (JSON), optional CSV/PNG")
    s.add_argument("--diameter", type=float, required=True, help="pothole length along the road (m)")
    s.add_argument("--edge-drop", dest="depth", type=float, required=True, help="bottom below the front edge (m)")
    s.add_argument("--edge-diff", type=float, default=0.0, help="rear edge height minus front edge height (m)")
    s.add_argument("--speed", type=float, required=True, help="m/s")
    s.add_argument("--vehicle", help="vehicle file (default: the model's own quarter car)")
    s.add_argument("--out", help="write v_x, a_z, ω and the mode as CSV (a high-rate log for detect)")
    s.add_argument("--rate", type=float, default=1000.0, help="sample rate of --out (Hz)")
    s.add_argument("--plot", help="PNG of a_z, ω and the mode")
    s.set_defaults(func=cmd_simulate)
    d = ph.add_parser("detect", help="UKF mode-confidence detection on a high-rate log (CSV t, vx, az, omega)")
    d.add_argument("log")
    d.add_argument("--vehicle")
    d.set_defaults(func=cmd_detect)
    t = ph.add_parser("reset-table", help="tabulate the multi-phase pothole reset for the mode service (ch. 5)")
    t.add_argument("--vehicle")
    t.add_argument("--out", required=True)
    t.set_defaults(func=cmd_reset_table)
