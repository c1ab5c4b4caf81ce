"""Choose the detector a pipeline runs: Algorithm 3.1's thresholds or its learned decision.

``detector.decision``:

* ``"thresholds"`` — :class:`~onboard.detection.algorithm31.AnomalyDetector`, the thesis's
  Algorithm 3.1 with the calibrated th₁/th₂ tables;
* ``"learned"`` — :class:`~onboard.detection.window.WindowDetector` with the model file
  ``detector.model`` (the shipped one that fits the car when empty); refused, with the reason,
  when the car lacks a channel the model reads or the estimator is not the one it was trained on;
* ``"auto"`` (default) — learned where it applies, otherwise thresholds (the reason is logged).

Several models ship (``models/window_jdp*.npz``), one per deflection sensor set, each with
``BodyAccelZ`` and ``RollRate``: ``window_jdp_fl`` (``SuspDeflFL``, the thesis's chapter 3 set),
``window_jdp`` (``SuspDeflFL``, ``SuspDeflRL``: the default car), ``window_jdp_front`` (both
fronts) and ``window_jdp_4corner`` (all four).  A model
records the outputs its JDP estimator was built on (``estimator_outputs``: the half-car (3.1)–(3.3)
for the training car's sensors); of the shipped models whose channels the car has, the one
trained on the car's own estimator outputs is chosen, else the one reading the most channels.
"""
from __future__ import annotations

import logging
from pathlib import Path

from onboard.detection.algorithm31 import AnomalyDetector, DetectorConfig
from onboard.detection.modebanks import ModeBanks, bank_cs, bank_mode, bank_modes_for, read_mode_banks
from onboard.detection.plantid import HopBands, hop_frequency_hz
from onboard.detection.templates import TemplateBank
from onboard.detection.trees import TreeEnsemble, load_models, read_arrays, read_meta
from onboard.detection.window import WindowDetector, WindowLayout, trained_wheelbase
from onboard.errors import ConfigError
from onboard.vehicle import Vehicle

log = logging.getLogger(__name__)

MODELS_DIR = Path(__file__).resolve().parent / "models"
SHIPPED_MODEL = MODELS_DIR / "window_jdp.npz"          # the thesis car's sensor set


def shipped_models() -> list[Path]:
    return sorted(MODELS_DIR.glob("window_jdp*.npz"))


def vehicle_signals(vehicle: Vehicle) -> set[str]:
    """The contract signals ``vehicle`` declares (its ``[sensors]``)."""
    s = {f"SuspDefl{c}" for c in vehicle.sensors.susp_defl}
    if vehicle.sensors.body_accel_z:
        s.add("BodyAccelZ")
    if vehicle.sensors.roll_rate:
        s.add("RollRate")
    return s


Loaded = tuple[dict[str, TreeEnsemble], TemplateBank | None, TemplateBank | None, dict[int, ModeBanks]]


def _load(path: str | Path) -> Loaded:
    """The model file's ensembles: ``decide`` (and ``label``, if trained; a single unnamed one
    decides), its template bank and its rear-axle bank, where the decision reads them, and the banks
    of other damping modes it holds (:mod:`onboard.detection.modebanks`)."""
    arrs = read_arrays(path)
    models = load_models(path, arrs)
    if "" in models:
        models["decide"] = models.pop("")
    if "decide" not in models:
        raise ConfigError(f"detector model {path}: no 'decide' ensemble")
    where = f"detector model {path}"
    return (models, TemplateBank.from_arrays(arrs, where=where),
            TemplateBank.from_arrays(arrs, prefix="rear_bank.", where=where), read_mode_banks(arrs, where))


def _fit(meta: dict[str, str], vehicle: Vehicle, estimator_kind: str) -> None:
    """Raise, with the reason, where a model of this metadata cannot run on ``vehicle``."""
    layout = WindowLayout.from_meta(meta)
    lacking = [c for c in layout.channels if c not in vehicle_signals(vehicle)]
    if lacking:
        raise ConfigError(f"the learned decision reads {', '.join(lacking)}, which vehicle {vehicle.name!r} "
                          "does not have (detector.decision = 'thresholds' runs without it)")
    trained = meta.get("estimator", "jdp")
    if trained != estimator_kind:
        raise ConfigError(f"the detector model was trained on the {trained} estimator's ŵ, "
                          f"not the {estimator_kind}'s (detector.decision = 'thresholds')")


def plant_bands(layout: WindowLayout, vehicle: Vehicle, period_s: float) -> HopBands | None:
    """The wheel-hop bands a layout reads, on ``vehicle``'s file (None where it reads none)."""
    if not layout.n_plant:
        return None
    return HopBands(len(layout.defl_columns), hop_frequency_hz(vehicle), layout.plant_bands, period_s,
                    layout.plant_tau_s)


def _applicable(loaded: Loaded, cfg: DetectorConfig, vehicle: Vehicle, estimator_kind: str,
                period_s: float) -> WindowDetector:
    models, bank, rear, mode_banks = loaded
    model = models["decide"]
    _fit(model.meta, vehicle, estimator_kind)
    layout = WindowLayout.from_meta(model.meta)
    # a model that records no bank mode was made in the training car's default mode: where it holds no
    # other modes' banks, its one bank judges every mode, as it always did
    own_mode = bank_mode(model.meta)
    if mode_banks and own_mode is None:
        raise ConfigError("detector model holds banks per damping mode but records no bank.damping_mode "
                          "for its own bank")
    mode_map: dict[int, int] = {}
    if own_mode is not None and mode_banks:
        cs = bank_cs(model.meta)
        mode_map = bank_modes_for(vehicle.damping_modes_ns_per_m, {own_mode, *mode_banks}, cs)
        if cs is not None and any(m != b for m, b in mode_map.items()):
            log.info("detector: vehicle %r's damping modes are judged with the model's banks of modes %s "
                     "(nearest c_s)", vehicle.name, ", ".join(f"{m}->{b}" for m, b in mode_map.items()))
    det = WindowDetector(cfg, model, layout, cfg.model_threshold or None, models.get("label"), bank,
                         plant_bands(layout, vehicle, period_s), rear_bank=rear, wheelbase_m=vehicle.wheelbase_m,
                         bank_mode=own_mode, mode_banks=mode_banks, mode_map=mode_map)
    bank_car = model.meta.get("bank.vehicle", model.meta.get("training.vehicle"))
    if bank is not None and bank_car is not None and bank_car != vehicle.name:
        log.info("detector model's template banks were built for vehicle %r, not %r: `v2c2v sim fit-bank "
                 "MODEL --vehicle FILE --out OUT` builds them for this car (docs/estimation.md)", bank_car,
                 vehicle.name)
    trained = trained_wheelbase(model, rear)
    if trained is None:
        log.info("detector model records no training wheelbase: vehicle %r's rear axle is read where the "
                 "training car's was", vehicle.name)
    elif det.rear_shift_m:
        log.info("detector: vehicle %r has a %.2f m wheelbase, the model's training car %.2f m: the rear axle's "
                 "signals are read %+.2f m on", vehicle.name, vehicle.wheelbase_m, trained, det.rear_shift_m)
    return det


def estimator_outputs(vehicle: Vehicle) -> str:
    """The JDP's outputs for ``vehicle`` (what a model's ŵ was computed from), as recorded in a model."""
    from onboard.halfcar import build_halfcar
    return ",".join(build_halfcar(vehicle, check=False).outputs)


def choose_shipped(vehicle: Vehicle, estimator_kind: str, paths: list[Path] | None = None) -> Path:
    """The shipped model for ``vehicle``: of those that fit, the one trained on the car's own
    estimator outputs, else the one reading the most channels; a ConfigError says why none fits."""
    paths = shipped_models() if paths is None else paths
    if not paths:
        raise ConfigError(f"no detector model in {MODELS_DIR}")
    own = estimator_outputs(vehicle)
    fits, reasons = [], []
    for p in paths:
        try:
            meta = read_meta(p)
            _fit(meta, vehicle, estimator_kind)
        except ConfigError as e:
            reasons.append(str(e))
            continue
        fits.append((meta.get("estimator_outputs") == own, len(WindowLayout.from_meta(meta).channels), p.name, p))
    if not fits:
        raise ConfigError(reasons[0] if len(reasons) == 1 else "; ".join(sorted(set(reasons))))
    best = max(fits)
    if not best[0]:
        log.info("detector model %s was trained on another sensor set than vehicle %r's estimator (%s)",
                 best[2], vehicle.name, own)
    return best[3]


def make_detector(cfg: DetectorConfig, vehicle: Vehicle, estimator_kind: str,
                  period_s: float = 0.01) -> AnomalyDetector | WindowDetector:
    """The detector ``cfg.decision`` asks for (see the module docstring); ``period_s`` is the loop's."""
    if cfg.decision == "thresholds":
        return AnomalyDetector(cfg, vehicle.wheelbase_m)
    if cfg.model:                                    # a model asked for by name must load
        loaded = _load(cfg.model)
        if cfg.decision == "learned":
            return _applicable(loaded, cfg, vehicle, estimator_kind, period_s)
        try:
            return _applicable(loaded, cfg, vehicle, estimator_kind, period_s)
        except ConfigError as e:
            log.info("detector: Algorithm 3.1 thresholds (%s)", e)
            return AnomalyDetector(cfg, vehicle.wheelbase_m)
    try:
        path = choose_shipped(vehicle, estimator_kind)
    except ConfigError as e:
        if cfg.decision == "learned":
            raise
        log.info("detector: Algorithm 3.1 thresholds (%s)", e)
        return AnomalyDetector(cfg, vehicle.wheelbase_m)
    return _applicable(_load(path), cfg, vehicle, estimator_kind, period_s)
