"""CPU time of the trainer's drives (simulate, write through the DBC, replay, collect candidates).

Times drives 0–3 of the default car's shipped recipe (``v2c2v sim train-detector --renderings
envelope,multiphase --noise 0.75,1.5 --c0 0.3``, the shipped front bank): two with the tyre
enveloping rendering and two with the chapter 2 multi-phase tyre model, by the process's CPU time,
and prints each drive's candidates (a change that only makes the simulator faster leaves them as
they were).  With ``--against REV`` the same drives are timed by git revision REV's checkout in a
child process, the two alternating for ``--rounds`` rounds; it prints the ratio of their totals.

Run: python benchmarks/training_drive_speed.py [--against REV [--rounds N]]
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

#: run in a child process with the checkout at argv[1] first on the path: [(drive, rendering, CPU s, candidates)]
_TIME_DRIVES = '''
import json, logging, sys, time
root = sys.argv[1]
sys.path.insert(0, root)
import onboard
assert onboard.__file__.startswith(root), f"imported {onboard.__file__}, not from {root}"
from onboard.config import PipelineConfig
from onboard.detection.window import WindowLayout
from onboard.vehicle import load_vehicle
from replay.sim import train_detector as td
logging.basicConfig(level=logging.ERROR)
v = load_vehicle(None)
ch = td.window_channels(v)
bank = td.bank_from(root + "/onboard/detection/models/window_jdp.npz", v, ch)
layout = WindowLayout(channels=ch, templates=bank.n_features, c0=0.3)
out = []
for k in range(4):
    spec = td.training_spec(k, 1000, 120.0, ("envelope", "multiphase"), (0.75, 1.5))
    t = time.process_time()
    d = td.collect_drive(spec, v, v, PipelineConfig(), layout, bank)
    out.append((k, spec.pothole_model, time.process_time() - t, len(d.s)))
print(json.dumps(out))
'''


def time_drives(root: Path) -> list[tuple[int, str, float, int]]:
    """Drives 0–3 of the recipe timed by the checkout at ``root`` (a child process)."""
    res = subprocess.run([sys.executable, "-c", _TIME_DRIVES, str(root)], capture_output=True, text=True,
                         cwd=tempfile.gettempdir())
    if res.returncode != 0:
        last = (res.stderr.strip().splitlines() or ["no output"])[-1]
        raise SystemExit(f"training drives by the checkout at {root} failed: {last}")
    return [tuple(r) for r in json.loads(res.stdout.strip().splitlines()[-1])]


def show(name: str, rows) -> float:
    total = sum(r[2] for r in rows)
    print(f"  {name}: " + ", ".join(f"drive {k} ({kind}) {cpu:.2f} s, {n} candidates" for k, kind, cpu, n in rows)
          + f"; total {total:.2f} s")
    return total


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--against", metavar="REV", help="also time git revision REV's checkout, alternating")
    ap.add_argument("--rounds", type=int, default=2, help="rounds of the comparison (default 2)")
    args = ap.parse_args()
    if args.rounds < 1:
        ap.error("--rounds: at least 1")
    if not args.against:
        show("this checkout", time_drives(ROOT))
        return
    with tempfile.TemporaryDirectory() as d:
        wt = Path(d) / "rev"
        try:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(wt), args.against],
                           check=True, capture_output=True, text=True)
        except subprocess.CalledProcessError as e:
            raise SystemExit(f"--against {args.against}: {e.stderr.strip()}") from None
        except FileNotFoundError:
            raise SystemExit("--against: needs git on the PATH and this checkout to be a git clone") from None
        try:
            for k in range(args.rounds):
                print(f"round {k + 1} (CPU seconds per training drive):")
                a = show(args.against, time_drives(wt))
                b = show("this checkout", time_drives(ROOT))
                print(f"  ratio {b / a:.2f} (below 1: this checkout is faster)")
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(wt)], capture_output=True)


if __name__ == "__main__":
    main()
