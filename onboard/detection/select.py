"""Choose the detector a pipeline runs: Algorithm 3.1's thresholds or its learned decision.

``detector.decision``:

* ``"thresholds"`` — :class:`~onboard.detection.algorithm31.AnomalyDetector`, the thesis's
  Algorithm 3.1 with the calibrated th₁/th₂ tables;
* ``"learned"`` — :class:`~onboard.detection.window.WindowDetector` with the model file
  ``detector.model`` (the shipped one when empty); refused, with the reason, when the car
  lacks a channel the model reads or the estimator is not the one it was trained on;
* ``"auto"`` (default) — learned where it applies, otherwise thresholds (the reason is logged).
"""
from __future__ import annotations

import logging
from pathlib import Path

from onboard.detection.algorithm31 import AnomalyDetector, DetectorConfig
from onboard.detection.trees import TreeEnsemble, load_models
from onboard.detection.window import WindowDetector, WindowLayout
from onboard.errors import ConfigError
from onboard.vehicle import Vehicle

log = logging.getLogger(__name__)

SHIPPED_MODEL = Path(__file__).resolve().parent / "models" / "window_jdp.npz"


def vehicle_signals(vehicle: Vehicle) -> set[str]:
    """The contract signals ``vehicle`` declares (its ``[sensors]``)."""
    s = {f"SuspDefl{c}" for c in vehicle.sensors.susp_defl}
    if vehicle.sensors.body_accel_z:
        s.add("BodyAccelZ")
    if vehicle.sensors.roll_rate:
        s.add("RollRate")
    return s


def _load(path: str | Path) -> dict[str, TreeEnsemble]:
    """The model file's ensembles: ``decide`` (and ``label``, if trained); a single unnamed one decides."""
    models = load_models(path)
    if "" in models:
        models["decide"] = models.pop("")
    if "decide" not in models:
        raise ConfigError(f"detector model {path}: no 'decide' ensemble")
    return models


def _applicable(models: dict[str, TreeEnsemble], cfg: DetectorConfig, vehicle: Vehicle, estimator_kind: str) -> WindowDetector:
    model = models["decide"]
    layout = WindowLayout.from_meta(model.meta)
    lacking = [c for c in layout.channels if c not in vehicle_signals(vehicle)]
    if lacking:
        raise ConfigError(f"the learned decision reads {', '.join(lacking)}, which vehicle {vehicle.name!r} "
                          "does not have (detector.decision = 'thresholds' runs without it)")
    trained = model.meta.get("estimator", "jdp")
    if trained != estimator_kind:
        raise ConfigError(f"the detector model was trained on the {trained} estimator's ŵ, "
                          f"not the {estimator_kind}'s (detector.decision = 'thresholds')")
    return WindowDetector(cfg, model, layout, cfg.model_threshold or None, models.get("label"))


def make_detector(cfg: DetectorConfig, vehicle: Vehicle, estimator_kind: str) -> AnomalyDetector | WindowDetector:
    """The detector ``cfg.decision`` asks for (see the module docstring)."""
    if cfg.decision == "thresholds":
        return AnomalyDetector(cfg, vehicle.wheelbase_m)
    if cfg.decision == "learned" or cfg.model:       # a model asked for by name must load
        models = _load(cfg.model or SHIPPED_MODEL)
    else:
        try:
            models = _load(SHIPPED_MODEL)
        except ConfigError as e:
            log.warning("detector: Algorithm 3.1 thresholds (%s)", e)
            return AnomalyDetector(cfg, vehicle.wheelbase_m)
    if cfg.decision == "learned":
        return _applicable(models, cfg, vehicle, estimator_kind)
    try:
        return _applicable(models, cfg, vehicle, estimator_kind)
    except ConfigError as e:
        log.info("detector: Algorithm 3.1 thresholds (%s)", e)
        return AnomalyDetector(cfg, vehicle.wheelbase_m)
