"""Build a learned-decision model's template banks for another car (``v2c2v sim fit-bank``).

A model's trees judge the family scores of its template bank (:mod:`onboard.detection.templates`):
whitened matched filters of the *training car's* responses to small potholes, manholes, bumps and
joints, against *its* road noise.  On a car that is not the training car (another plant, another
wheelbase) those filters no longer fit: its responses and its road noise differ, its rear axle meets
the road's own bumps at another delay, and the rough road scores higher.  This rebuilds the banks by
simulation of the new car's vehicle file (:func:`~replay.sim.template_bank.build_bank`, the same
speeds, windows, road classes and deflection delay as the model's), so that the family scores keep
their meaning; the trees, the label model and the threshold are kept.  About 11 minutes on two cores
(twice that with a rear-axle bank), against an hour or more to train a model for the car.

The model records the car (``bank.vehicle``, ``bank.wheelbase_m``, and ``bank_from``); the runtime
says when a model's banks were built for another car than the one it runs on
(:func:`onboard.detection.select.make_detector`).  docs/estimation.md, "A car that is not the
training car", has the figures.
"""
from __future__ import annotations

import argparse
import dataclasses
import logging
import os
from pathlib import Path
from typing import Any

from onboard.detection.modebanks import bank_mode, mode_prefix, read_mode_banks
from onboard.detection.select import vehicle_signals
from onboard.detection.templates import TemplateBank
from onboard.detection.trees import read_arrays, read_meta, with_meta, write_arrays
from onboard.errors import ConfigError
from onboard.vehicle import Vehicle, load_vehicle
from replay.sim.road import Feature

log = logging.getLogger(__name__)


def parse_modes(text: str, vehicle: Vehicle) -> tuple[int, ...]:
    """``--modes``: ``all`` or a comma list of the car's damping modes (0 … n_modes − 1)."""
    if text.strip() == "all":
        return tuple(range(vehicle.n_modes))
    try:
        modes = tuple(sorted({int(x) for x in text.split(",")}))
    except ValueError:
        raise ConfigError(f"--modes: 'all' or a comma list of damping modes, got {text!r}") from None
    bad = [m for m in modes if not 0 <= m < vehicle.n_modes]
    if bad or not modes:
        raise ConfigError(f"--modes: vehicle {vehicle.name!r} has damping modes 0 to {vehicle.n_modes - 1}, "
                          f"got {text!r}")
    return modes


def bank_like(old: TemplateBank, vehicle: Vehicle, mode: int, rear: bool = False,
              speeds: tuple[float, ...] | None = None, **kw: Any) -> TemplateBank:
    """A bank like ``old`` (its channels, speed bins, windows, shifts and noise classes, so the trees read
    its family scores as ``old``'s) built by simulating ``vehicle`` in damping mode ``mode``
    (:func:`~replay.sim.template_bank.build_bank`; ``speeds`` and ``kw`` replace its defaults)."""
    from replay.sim.template_bank import NOISE_CLASSES, build_bank
    car = dataclasses.replace(vehicle, default_mode=mode)      # the bank's drives run in mode m
    return build_bank(car, old.channels, speeds=tuple(old.speeds) if speeds is None else speeds,
                      pre=old.pre, post=old.post, lag_lo=old.lag_lo, lag_hi=old.lag_hi,
                      road_classes=old.noise_classes or NOISE_CLASSES, rear=rear, **kw)


def fit_bank(path: str | Path, vehicle: Vehicle, out: str | Path, jobs: int = 1, progress: bool = True,
             speeds: tuple[float, ...] | None = None, features: list[tuple[str, Feature]] | None = None,
             phases_s: tuple[float, ...] | None = None, noise_s: float = 300.0,
             modes: tuple[int, ...] | None = None) -> dict[str, str]:
    """Write to ``out`` the model file ``path`` with its template banks built for ``vehicle``; returns the
    metadata keys it set.  ``modes``: the damping modes to build banks in (None: the car's
    ``default_mode`` only, the model's own bank).  The model's own bank is built in the default mode;
    each other mode's goes under :func:`~onboard.detection.modebanks.mode_prefix`.  Where the default
    mode is not among ``modes`` the model's own bank is kept, which must then be this car's.
    ``speeds``, ``features``, ``phases_s`` and ``noise_s`` replace the bank's speed bins and
    :func:`~replay.sim.template_bank.build_bank`'s defaults (smaller banks, for tests)."""
    from replay.sim.template_bank import PHASES_S
    from replay.sim.train_detector import _delay_ms
    arrs: dict[str, Any] = read_arrays(path)
    meta = read_meta(path)
    where = f"detector model {path}"
    front = TemplateBank.from_arrays(arrs, where=where)
    rear = TemplateBank.from_arrays(arrs, prefix="rear_bank.", where=where)
    if front is None:
        raise ConfigError(f"detector model {path}: it reads no template bank, so there is none to build")
    lacking = sorted(set(front.channels) - vehicle_signals(vehicle))
    if lacking:
        raise ConfigError(f"detector model {path} reads {', '.join(lacking)}, which vehicle {vehicle.name!r} "
                          "does not have")
    lo, hi = _delay_ms(meta.get("training.defl_delay_ms", "0"))
    if not (0.0 <= lo <= hi):
        raise ConfigError(f"detector model {path}: bad training.defl_delay_ms {meta['training.defl_delay_ms']!r}")
    own = vehicle.default_mode
    build = (own,) if modes is None else tuple(sorted(set(modes)))
    bad = [m for m in build if not 0 <= m < vehicle.n_modes]
    if bad:
        raise ConfigError(f"damping modes {bad}: vehicle {vehicle.name!r} has 0 to {vehicle.n_modes - 1}")
    bank_car = meta.get("bank.vehicle", meta.get("training.vehicle"))
    old_modes = read_mode_banks(arrs, where)
    if own not in build:
        recorded = bank_mode(meta, where)
        if bank_car != vehicle.name or (recorded if recorded is not None else own) != own:
            raise ConfigError(f"detector model {path}: its own bank was built for vehicle {bank_car!r} in damping "
                              f"mode {recorded if recorded is not None else 'not recorded'}, not for "
                              f"{vehicle.name!r} in its default mode {own}: build that too (--modes with {own})")
    kw: dict[str, Any] = dict(jobs=jobs, progress=progress, features=features, noise_s=noise_s,
                              phases_s=PHASES_S if phases_s is None else phases_s,
                              defl_delay_s=(lo + hi) / 2000.0)
    # the banks kept: another car's (or the model's old own bank's car's) modes go with a rebuilt own bank
    keep = set(old_modes) - set(build) if (own not in build or bank_car == vehicle.name) else set()
    dropped = sorted(set(old_modes) - set(build) - keep)
    if dropped:
        log.info("dropping the model's banks for damping modes %s: they were built for %r", dropped, bank_car)
    new = {k: v for k, v in arrs.items() if not (k.startswith(("bank.", "rear_bank.")) and own in build)
           and not any(k.startswith(mode_prefix(m)) or k.startswith(mode_prefix(m, rear=True))
                       for m in old_modes if m not in keep)}
    for m in build:
        for axle, old in (("front", front), ("rear-axle", rear)):
            if old is None:
                continue
            is_rear = axle == "rear-axle"
            log.info("building the %s bank for %s in damping mode %d (%d speed bins)", axle, vehicle.name, m,
                     len(old.speeds) if speeds is None else len(speeds))
            bank = bank_like(old, vehicle, m, rear=is_rear, speeds=speeds, **kw)
            prefix = ("rear_bank." if is_rear else "bank.") if m == own else mode_prefix(m, rear=is_rear)
            new |= bank.to_arrays(prefix)
    held = sorted({own, *keep, *build})
    changes = {"bank.damping_mode": str(own), "bank.modes": ",".join(map(str, held)),
               "bank.cs_ns_per_m": ",".join(f"{c:g}" for c in vehicle.damping_modes_ns_per_m)}
    if own in build:
        changes |= {"bank.vehicle": vehicle.name, "bank.wheelbase_m": f"{vehicle.wheelbase_m:g}",
                    "bank_from": f"sim fit-bank for {vehicle.name} (trees trained on "
                                 f"{meta.get('training.vehicle', 'a car not recorded')})"}
    else:
        changes["bank_from"] = meta.get("bank_from", "the model's own (trainer's) bank")
    # a mode's threshold was chosen for that mode's bank of the banks' car: it goes with the bank
    def stale(key: str) -> bool:
        mode = key.removeprefix("threshold.mode").removesuffix("_from")
        return (key.startswith("threshold.mode") and mode.isdigit()
                and (bank_car != vehicle.name or int(mode) in set(dropped)))
    drop = [k for k in meta if stale(k)]
    if drop:
        log.info("dropping the model's thresholds %s: they were chosen for the banks it had", ", ".join(
            k for k in drop if not k.endswith("_from")))
    write_arrays(out, with_meta(new, changes, where=str(path), drop=drop))
    return changes


def add_parser(sub) -> None:
    t = sub.add_parser("fit-bank", help="build a learned-decision model's template banks for another car "
                                        "(the trees kept)")
    t.add_argument("model", help="model file (.npz), e.g. onboard/detection/models/window_jdp.npz")
    t.add_argument("--vehicle", required=True, help="the car's vehicle file (shared/contracts/vehicle.md)")
    t.add_argument("--out", required=True, help="where to write the model for that car")
    t.add_argument("--jobs", type=int, default=2, help="processes (default 2)")
    t.add_argument("--modes", default="",
                   help="damping modes to build banks in: 'all' or a comma list (default: the car's default_mode, "
                        "the model's own bank; without it, the model's own bank is kept and must be this car's)")
    t.set_defaults(func=cmd_fit_bank)


def cmd_fit_bank(args: argparse.Namespace) -> int:
    if args.jobs < 1:
        raise ConfigError(f"--jobs must be at least 1, got {args.jobs}")
    if Path(args.out).resolve() == Path(args.model).resolve():
        raise ConfigError("--out: give another file than MODEL (the model's own banks are for its training car)")
    where = Path(args.out).resolve().parent
    if not (where.is_dir() and os.access(where, os.W_OK)):      # before 11 minutes of building, not after
        raise ConfigError(f"--out {args.out}: cannot write into {where} (no such folder, or not writable)")
    vehicle = load_vehicle(args.vehicle)
    modes = parse_modes(args.modes, vehicle) if args.modes else None
    changes = fit_bank(args.model, vehicle, args.out, jobs=args.jobs, modes=modes)
    log.info("wrote %s: %s; run it with detector.model = %r and --vehicle %s", args.out, changes["bank_from"],
             str(args.out), args.vehicle)
    return 0
