"""Live loop timing next to the simulated ECU, and the bus load the runtime keeps up with.

Part 1: the onboard runtime at 100 Hz for --seconds (60) with the simulated
ECU on the same virtual bus (same process, separate threads: the python-can
virtual interface is in-process; on SocketCAN they would be two processes).
Prints tick compute time p50/p99/max, loop lag and jitter p50/p99/max, and
overruns, split out: a *late wake-up* is an overrun where the loop had finished
its work in time and gone to sleep, and the OS woke it more than a period
after the deadline.  The bare 100 Hz timer (no work at all), run first alone
and then next to the simulated ECU (``--no-ecu-baseline`` skips that), measures
how often this machine does that; on a VM whose idle vCPU the host deschedules
it does so now and then whatever the loop's code.

Part 2: a sender thread floods the bus at increasing frame rates (known and
unknown IDs) for --load-seconds each while the runtime runs; a rate counts as
sustained when every frame sent reached the tracker and the loop had no
overrun.  Rates are shown as a share of a saturated 500 kbit/s bus (about
4,000 classic 8-byte frames/s).

Run: python benchmarks/runtime_loop.py [--seconds 60]
"""
from __future__ import annotations

import argparse
import itertools
import json
import logging
import threading
import time

import can

from onboard.config import PipelineConfig
from onboard.runtime.bus import CanPort
from onboard.runtime.damping import FixedModeSource
from onboard.runtime.live import OnboardRuntime
from onboard.vehicle import load_vehicle
from replay.sim.drive import DriveSpec
from replay.sim.ecu import SimEcu

SATURATED_500K = 4000.0


def bare_timer(seconds: float, next_to_ecu: bool = False) -> dict:
    """Baseline: the rate keeper with no work at all — what this machine's sleep/wake-up costs.

    With ``next_to_ecu`` the simulated ECU runs on a virtual bus beside it and the timer only
    drains its receive queue: the runtime's surroundings without the runtime's work.
    """
    from onboard.runtime.ratekeeper import Ratekeeper
    from onboard.runtime.realtime import realtime_loop
    ecu = port = ecu_port = None
    if next_to_ecu:
        ecu_port, port = CanPort("virtual", "bench-bare"), CanPort("virtual", "bench-bare")
        ecu = SimEcu(load_vehicle(), ecu_port, DriveSpec(duration_s=seconds + 10, speed_mps=12.0, road_class="B",
                                                         seed=2)).start()
    rk = Ratekeeper(100.0)
    t0 = time.monotonic()
    with realtime_loop():
        while time.monotonic() - t0 < seconds:
            rk.wait()
            if port is not None:
                port.drain()
    if ecu is not None:
        ecu.stop()
        ecu_port.close(); port.close()
    return rk.stats.summary()


def spin_gaps(seconds: float) -> dict:
    """Second baseline: a thread that never sleeps, reading the clock in a tight loop.

    Every gap between two consecutive reads is time the process was not running
    although it wanted to: the host (hypervisor, sandbox) or the kernel took a
    *running* CPU away.  It runs at normal priority — a SCHED_FIFO thread that
    never sleeps is throttled by the kernel for 50 ms of every second, which an
    earlier version of this benchmark measured by mistake (the bare timer left
    the thread at SCHED_FIFO; :func:`onboard.runtime.realtime.realtime_loop`
    now restores the policy).  It does not see the wake-up latency of an idle
    CPU; the bare timer does.
    """
    import os
    if hasattr(os, "sched_getscheduler") and os.sched_getscheduler(0) != os.SCHED_OTHER:
        raise RuntimeError("spin_gaps must run at normal priority (SCHED_FIFO would be throttled)")
    import numpy as np
    gaps = []
    t0 = last = time.monotonic()
    while last - t0 < seconds:
        now = time.monotonic()
        if now - last > 1e-4:
            gaps.append(now - last)
        last = now
    g = np.asarray(gaps) * 1000.0
    return {"stalls_over_0.1ms": len(g), "stalls_over_2ms": int((g > 2.0).sum()),
            "stall_ms_p99": float(np.percentile(g, 99)) if len(g) else 0.0,
            "stall_ms_max": float(g.max()) if len(g) else 0.0}


def loop_timing(seconds: float) -> dict:
    v = load_vehicle()
    ecu_port, rt_port = CanPort("virtual", "bench-loop"), CanPort("virtual", "bench-loop")
    ecu = SimEcu(v, ecu_port, DriveSpec(duration_s=seconds + 10, speed_mps=12.0, road_class="B", seed=2)).start()
    rt = OnboardRuntime(v, PipelineConfig(), rt_port, FixedModeSource(3))
    summary = rt.run(seconds)
    ecu.stop()
    ecu_port.close(); rt_port.close()
    return summary


def bus_load(rate: float, seconds: float) -> dict:
    v = load_vehicle()
    ch = f"bench-load-{rate}"
    tx, rt_port = CanPort("virtual", ch), CanPort("virtual", ch)
    rt = OnboardRuntime(v, PipelineConfig(), rt_port, FixedModeSource(2))
    stop = threading.Event()
    sent = [0]

    def sender() -> None:
        ids = itertools.cycle([0x100, 0x101, 0x110, 0x120, 0x3A0, 0x4B1, 0x5C2, 0x6D3])
        counters = {}
        t0 = time.monotonic()
        k = 0
        while not stop.is_set():
            due = t0 + k / rate
            now = time.monotonic()
            if due > now:
                time.sleep(min(due - now, 0.001))
                continue
            fid = next(ids)
            c = counters.get(fid, 0)
            counters[fid] = c + 1
            data = bytearray(8); data[7] = (c % 16) << 4
            if tx.send(can.Message(arbitration_id=fid, data=bytes(data), is_extended_id=False)):
                sent[0] += 1
            k += 1

    th = threading.Thread(target=sender, daemon=True)
    th.start()
    rt.run(seconds)
    stop.set(); th.join()
    time.sleep(0.2)
    rt.tick(time.time())      # drain the tail
    got = rt.tracker.stats.frames
    tx.close(); rt_port.close()
    loop = rt.rk.stats.summary()
    return {"rate_fps": rate, "sent": sent[0], "processed": got, "lost": sent[0] - got,
            "achieved_fps": round(sent[0] / seconds), "overruns": loop["overruns"], "lag_ms_p99": round(loop["lag_ms_p99"], 2),
            "share_of_saturated_500k": round(sent[0] / seconds / SATURATED_500K, 2),
            "queue_overflows": rt.port.stats.queue_overflows}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--load-seconds", type=float, default=10.0)
    ap.add_argument("--rates", default="2000,4000,8000,12000")
    ap.add_argument("--ecu-baseline", action=argparse.BooleanOptionalAction, default=True,
                    help="also time the bare timer next to the simulated ECU (its surroundings without its work)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)
    base = bare_timer(args.seconds)
    print(f"baseline, bare 100 Hz timer with no work for {args.seconds:.0f} s: {base['overruns']} overruns "
          f"({base['late_wakeups']} late wake-ups), "
          f"lag p50 {base['lag_ms_p50']:.3f} ms p99 {base['lag_ms_p99']:.3f} ms max {base['lag_ms_max']:.3f} ms, "
          f"jitter p99 {base['jitter_ms_p99']:.3f} ms")
    if args.ecu_baseline:
        be = bare_timer(args.seconds, next_to_ecu=True)
        print(f"baseline, bare 100 Hz timer next to the simulated ECU for {args.seconds:.0f} s: {be['overruns']} "
              f"overruns ({be['late_wakeups']} late wake-ups), lag p50 {be['lag_ms_p50']:.3f} ms "
              f"p99 {be['lag_ms_p99']:.3f} ms max {be['lag_ms_max']:.3f} ms")
    spin = spin_gaps(min(args.seconds, 20.0))
    print(f"baseline, a thread that never sleeps for {min(args.seconds, 20.0):.0f} s: "
          f"{spin['stalls_over_2ms']} stalls over 2 ms (p99 of stalls over 0.1 ms {spin['stall_ms_p99']:.3f} ms, "
          f"max {spin['stall_ms_max']:.3f} ms): time a running process was not run")
    s = loop_timing(args.seconds)
    lp = s["loop"]
    print(f"loop at 100 Hz for {args.seconds:.0f} s next to the simulated ECU: {lp['ticks']} ticks, "
          f"{lp['overruns']} overruns ({lp['late_wakeups']} late wake-ups), {lp['skipped_ticks']} skipped")
    print(f"  tick compute  p50 {lp['compute_ms_p50']:.3f} ms  p99 {lp['compute_ms_p99']:.3f} ms  "
          f"max {lp['compute_ms_max']:.3f} ms")
    print(f"  lag           p50 {lp['lag_ms_p50']:.3f} ms  p99 {lp['lag_ms_p99']:.3f} ms  max {lp['lag_ms_max']:.3f} ms")
    print(f"  jitter        p50 {lp['jitter_ms_p50']:.3f} ms  p99 {lp['jitter_ms_p99']:.3f} ms  max {lp['jitter_ms_max']:.3f} ms")
    print(f"  lag p99 ratio to the bare timer: {lp['lag_ms_p99'] / max(base['lag_ms_p99'], 1e-9):.2f}")
    print(f"  frames {s['signals']['frames']}, stale periods {s['signals']['stale_periods']}, "
          f"damping commands {s['damping']['commands_sent']}, mode in force {s['mode_in_force']}")
    for rate in [float(r) for r in args.rates.split(",")]:
        r = bus_load(rate, args.load_seconds)
        print("bus load " + json.dumps(r))


if __name__ == "__main__":
    main()
