"""A car whose wheelbase is not the training car's: the learned decision reads its rear axle where
the rear wheel meets what the front met (onboard/detection/window.py, ``rear_shift_m``)."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from onboard.detection.algorithm31 import DetectorConfig
from onboard.detection.select import SHIPPED_MODEL, make_detector
from onboard.detection.trees import load_models, read_meta, update_meta
from onboard.detection.window import WindowDetector, WindowLayout, trained_wheelbase, window_features
from onboard.errors import ConfigError

HATCH = Path(__file__).resolve().parents[1] / "benchmarks" / "vehicles" / "compact-hatch.toml"


def _drive_past(wheelbase_m: float, seed: int = 3):
    """Buffered arrays of a car at 12 m/s past a candidate at s = 20 m (the front axle's odometer):
    rough channels, and a smooth dip in the road that the rear deflection meets one wheelbase on (the
    rear wheel at odometer s is at s − wheelbase)."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, 3.5, 0.01)
    s = 12.0 * t
    i = int(np.searchsorted(s, 20.0))
    w = rng.normal(scale=0.05, size=(len(t), 2))
    fl = 0.002 * np.sin(2 * np.pi * s / 1.7) + 0.01 * np.exp(-((s - s[i]) / 0.3) ** 2)
    under_rear = s - wheelbase_m
    rl = 0.002 * np.sin(2 * np.pi * under_rear / 2.3) - 0.02 * np.exp(-((under_rear - s[i]) / 0.3) ** 2)
    acc, roll = rng.normal(size=len(t)), rng.normal(size=len(t))
    ch = np.stack([fl, rl, acc, roll], axis=1)
    a = np.abs(w).max(axis=1) / 0.25
    return i, t, s, np.full(len(t), 12.0), w, ch, a


def test_rear_deflection_is_read_one_wheelbase_on_whatever_the_cars_wheelbase():
    """The rear wheel's hit of a car with a 2.60 m wheelbase, read with the shift 2.60 − 2.87, gives the
    rear-rate features the training car (2.87 m) gives for the same hit; the front and body channels are
    read where they were.  Read without the shift, the rear features are off."""
    lay = WindowLayout()
    n = len(lay.grid)
    rear = slice(3 * n, 4 * n)         # v̂₁, v̂₂, FL rate, RL rate, BodyAccelZ, RollRate, context
    train = window_features(lay, *_drive_past(2.87))
    short = _drive_past(2.60)
    aligned = window_features(lay, *short, rear_shift_m=2.60 - 2.87)
    plain = window_features(lay, *short)
    scale = np.abs(train[rear]).max()
    assert scale > 0.05                                        # the hit is in the window
    assert np.abs(aligned[rear] - train[rear]).max() < 0.1 * scale      # linear interpolation between samples
    assert np.abs(plain[rear] - train[rear]).max() > 1.0 * scale
    others = np.r_[0:3 * n, 4 * n:len(plain)]
    np.testing.assert_array_equal(aligned[others], plain[others])


def test_the_shift_is_the_cars_wheelbase_less_the_training_cars(vehicle, tmp_path, caplog):
    """The shipped models record their training car's wheelbase; the detector takes the car's from its
    vehicle file and reads the rear axle that much further on (0 for the training car itself).  A model
    that records none reads it where it is; a bad record or wheelbase is refused."""
    for path in sorted(SHIPPED_MODEL.parent.glob("window_jdp*.npz")):
        assert float(read_meta(path)["training.wheelbase_m"]) == vehicle.wheelbase_m
    assert make_detector(DetectorConfig(), vehicle, "jdp").rear_shift_m == 0.0
    hatch = dataclasses.replace(vehicle, name="hatch", wheelbase_m=2.60)
    with caplog.at_level("INFO", logger="onboard.detection.select"):
        det = make_detector(DetectorConfig(), hatch, "jdp")
    assert isinstance(det, WindowDetector) and det.rear_shift_m == pytest.approx(-0.27)
    assert "has a 2.60 m wheelbase, the model's training car 2.87 m" in caplog.text and "-0.27 m on" in caplog.text

    models = load_models(SHIPPED_MODEL)
    decide = models["decide"]
    old = dataclasses.replace(decide, meta={k: v for k, v in decide.meta.items() if k != "training.wheelbase_m"})
    assert trained_wheelbase(old) is None
    assert WindowDetector(DetectorConfig(), old, bank=_bank(), wheelbase_m=2.6).rear_shift_m == 0.0
    bad = dataclasses.replace(decide, meta=decide.meta | {"training.wheelbase_m": "long"})
    with pytest.raises(ConfigError, match="training.wheelbase_m"):
        WindowDetector(DetectorConfig(), bad, bank=_bank(), wheelbase_m=2.6)
    with pytest.raises(ConfigError, match="wheelbase"):
        WindowDetector(DetectorConfig(), decide, bank=_bank(), wheelbase_m=float("nan"))


def _bank():
    from onboard.detection.select import _load
    return _load(SHIPPED_MODEL)[1]


def test_update_meta_sets_keys_and_keeps_the_trees(tmp_path):
    """update_meta rewrites one ensemble's metadata and copies every array else unchanged; a write that
    fails leaves the file as it was."""
    out = tmp_path / "m.npz"
    was = update_meta(SHIPPED_MODEL, {"training.wheelbase_m": "3.1", "note": "x"}, out)
    assert was == read_meta(SHIPPED_MODEL)
    new = read_meta(out)
    assert new["training.wheelbase_m"] == "3.1" and new["note"] == "x"
    assert {k: v for k, v in new.items() if k not in ("training.wheelbase_m", "note")} == \
        {k: v for k, v in was.items() if k != "training.wheelbase_m"}
    a, b = np.load(SHIPPED_MODEL), np.load(out)
    assert set(a.files) == set(b.files)
    assert all(np.array_equal(a[k], b[k]) for k in a.files if not k.startswith("decide.meta_"))
    before = out.read_bytes()
    with pytest.raises(ConfigError, match="cannot write"):
        update_meta(out, {"x": "1"}, tmp_path / "no" / "such" / "dir" / "m.npz")
    assert out.read_bytes() == before


def test_fit_bank_builds_a_models_templates_for_another_car(vehicle, tmp_path, caplog):
    """sim fit-bank: the same trees, labels and threshold with a bank simulated on the other car's file
    (here a small one: one speed bin, one template per family, one phase); the runtime runs it on that
    car and says when a model's banks are another car's.  A model without a bank, a car without the
    bank's channels and --out over the model itself are refused."""
    from onboard.cli import main
    from onboard.detection.templates import FAMILIES
    from replay.sim.fit_bank import fit_bank
    from replay.sim.template_bank import template_features
    hatch = dataclasses.replace(vehicle, name="hatch", wheelbase_m=2.60, unsprung_mass_kg=34.0,
                                tire_stiffness_n_per_m=210000.0)
    one_each = [next(f for f in template_features() if f[0] == fam) for fam in FAMILIES]
    out = tmp_path / "hatch.npz"
    small = dict(progress=False, speeds=(12.5,), features=one_each, phases_s=(0.0,), noise_s=30.0)
    changes = fit_bank(SHIPPED_MODEL, hatch, out, **small)
    assert changes["bank.vehicle"] == "hatch" and changes["bank.wheelbase_m"] == "2.6"
    old, new = load_models(SHIPPED_MODEL), load_models(out)
    for name in ("decide", "label"):
        assert all(np.array_equal(getattr(old[name], k), getattr(new[name], k))
                   for k in ("feature", "threshold", "value", "left", "right"))
    assert new["decide"].meta["threshold"] == old["decide"].meta["threshold"]
    assert "sim fit-bank for hatch (trees trained on midsize-sedan)" == new["decide"].meta["bank_from"]
    shipped_bank, bank = _bank(), _bank_of(out)
    assert bank.speeds.tolist() == [12.5] and set(bank.families) == set(FAMILIES)
    fit_bank(SHIPPED_MODEL, vehicle, tmp_path / "sedan.npz", **small)        # the same small bank, for the sedan
    sedan = _bank_of(tmp_path / "sedan.npz")
    assert bank.filters.shape == sedan.filters.shape and len(shipped_bank.speeds) > 1
    assert np.abs(bank.norms - sedan.norms).max() > 0.05 * sedan.norms.max()   # the hatch's responses

    cfg = dataclasses.replace(DetectorConfig(), model=str(out))
    with caplog.at_level("INFO", logger="onboard.detection.select"):
        det = make_detector(cfg, hatch, "jdp")
        assert isinstance(det, WindowDetector) and det.bank is not None and det.rear_shift_m == pytest.approx(-0.27)
        assert "fit-bank" not in caplog.text
        make_detector(DetectorConfig(), hatch, "jdp")                      # the shipped model on the hatch
    assert "built for vehicle 'midsize-sedan', not 'hatch'" in caplog.text and "sim fit-bank" in caplog.text

    bare = tmp_path / "bare.npz"
    from onboard.detection.trees import read_arrays, write_arrays
    write_arrays(bare, {k: v for k, v in read_arrays(SHIPPED_MODEL).items() if not k.startswith("bank.")})
    with pytest.raises(ConfigError, match="no template bank"):
        fit_bank(bare, hatch, tmp_path / "x.npz", progress=False)
    blind = dataclasses.replace(hatch, sensors=dataclasses.replace(hatch.sensors, susp_defl=("FL",)))
    with pytest.raises(ConfigError, match="SuspDeflRL"):
        fit_bank(SHIPPED_MODEL, blind, tmp_path / "x.npz", progress=False)
    assert main(["sim", "fit-bank", str(out), "--vehicle", "x.toml", "--out", str(out)]) == 2
    # an --out that cannot be written is refused at once, not after the banks are built
    assert main(["sim", "fit-bank", str(out), "--vehicle", str(HATCH),
                 "--out", str(tmp_path / "no" / "such" / "x.npz")]) == 2
    assert not (tmp_path / "x.npz").exists()


def _bank_of(path):
    from onboard.detection.templates import TemplateBank
    from onboard.detection.trees import read_arrays
    return TemplateBank.from_arrays(read_arrays(path))


def _always(layout: WindowLayout, trained_wb: float):
    """A one-leaf ensemble that accepts every candidate (probability 0.99), trained 'on' ``trained_wb``."""
    from onboard.detection.trees import TreeEnsemble
    one = lambda v, dt: np.array([[v]], dt)
    meta = layout.to_meta() | {"threshold": "0.5", "n_features": str(layout.n_features),
                               "training.wheelbase_m": f"{trained_wb:g}"}
    return TreeEnsemble(one(0, np.int32), one(0.0, float), one(0, np.int32), one(0, np.int32), one(False, bool),
                        one(True, bool), one(4.6, float), np.array([0.0]), np.array([0], np.int32), 1, meta)


def _reports(det: WindowDetector, peaks_m: list[float]) -> list[float]:
    """Drive at 12 m/s over ŵ pulses peaking at ``peaks_m``; the odometer of each report's peak."""
    th2 = det.layout.th2(12.0)
    out = []
    for k in range(int(60.0 / 0.12)):
        s = 0.12 * k
        w = sum(3.0 * th2 * np.exp(-((s - p) / 0.25) ** 2) for p in peaks_m)
        out += det.step(0.01 * k, s, 12.0, float(w), 0.0, (0.0,))
    out += det.flush()
    return [d.s_onset for d in out]


def test_on_a_longer_car_the_rear_axles_echo_is_not_a_second_report():
    """A 3.60 m car on a model trained at 2.87 m: the rear axle's echo of a feature, 0.9 m past one
    wheelbase, joins the feature's report, where a second feature 2 m further still makes its own.  On
    the training car's wheelbase (its trees turn such echoes down) the same accepting model reports the
    echo, and the second feature merges into it."""
    lay = WindowLayout(channels=("BodyAccelZ",))
    peaks = [20.0, 20.0 + 3.6 + 0.9, 20.0 + 3.6 + 2.9]
    long_car = WindowDetector(DetectorConfig(), _always(lay, 2.87), lay, wheelbase_m=3.60)
    found = _reports(long_car, peaks)
    assert len(found) == 2 and abs(found[0] - 20.0) < 1.0 and abs(found[1] - peaks[2]) < 1.0, found
    assert long_car.stats.echoes_suppressed == 1
    same = WindowDetector(DetectorConfig(), _always(lay, 2.87), lay, wheelbase_m=2.87)
    found = _reports(same, peaks)
    assert len(found) == 2 and abs(found[1] - peaks[1]) < 1.0 and same.stats.echoes_suppressed == 0, found
