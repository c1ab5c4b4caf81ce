"""Template banks per damping mode (onboard/detection/modebanks.py): a candidate is judged with the
bank of the mode the damper ECU reports (``DampingModeActual``), where the model file holds one."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from onboard.config import PipelineConfig
from onboard.detection.algorithm31 import DetectorConfig
from onboard.detection.modebanks import bank_mode, check_like, mode_bank_arrays, read_mode_banks
from onboard.detection.select import SHIPPED_MODEL, _load, make_detector
from onboard.detection.trees import load_models, read_arrays, read_meta, with_meta, write_arrays
from onboard.detection.window import WindowDetector, WindowLayout
from onboard.errors import ConfigError
from onboard.pipeline import OnboardPipeline
from onboard.replay_run import make_tracker, replay_frames
from replay.sim.drive import DriveSpec, simulate_drive
from replay.logs import drive_frames

SEDAN_FILE = Path(__file__).resolve().parents[1] / "onboard" / "vehicles" / "midsize-sedan.toml"


@pytest.fixture(scope="module")
def shipped():
    models, bank, rear, modes = _load(SHIPPED_MODEL)
    return models["decide"], bank, modes


@pytest.fixture(scope="module")
def mode4_drive(vehicle):
    """A class-B drive with the damper in its stiffest mode (4; the training drives were in mode 2)."""
    return simulate_drive(DriveSpec(duration_s=30.0, seed=4711, speed_range_mps=(8, 20), road_class="B",
                                    damping_mode=4), vehicle, vehicle)


def _plain_model(tmp_path) -> Path:
    """The shipped default model with one bank, as models were before banks per mode: no other mode's
    bank, no bank mode, no threshold per mode."""
    arrs = {k: v for k, v in read_arrays(SHIPPED_MODEL).items() if not k.startswith("mode")}
    meta = {k: v for k, v in read_meta(SHIPPED_MODEL).items()
            if k not in ("bank.damping_mode", "bank.modes") and not k.startswith("threshold.mode")}
    prefix = "decide." if "names" in arrs else ""
    arrs |= {prefix + "meta_keys": np.array(list(meta), dtype=str),
             prefix + "meta_values": np.array(list(meta.values()), dtype=str)}
    out = tmp_path / "plain.npz"
    write_arrays(out, arrs)
    return out


def _collect(drive, vehicle, layout, **banks) -> np.ndarray:
    """The features a collecting detector (no model) gives every candidate of ``drive``."""
    cfg = PipelineConfig()
    det = WindowDetector(cfg.detector, None, layout, **banks)
    replay_frames(list(drive_frames(drive)), vehicle, cfg, make_tracker(vehicle, cfg),
                  pipeline=OnboardPipeline(vehicle, cfg, detector=det))
    return np.array([c.features for c in det.collected])


def test_a_candidate_is_judged_with_the_bank_of_the_damping_mode_in_force(vehicle, shipped, mode4_drive, caplog):
    """A drive in damping mode 4: the pipeline tells the detector the mode the log reports, so its
    candidates get mode 4's bank's family scores (here a stand-in bank, the model's with its filters
    halved), the very features that bank gives as the model's own; the window's other features are
    untouched.  In a mode the file holds no bank for, the model's own bank judges, and the log says
    so once."""
    model, bank, _ = shipped
    layout = WindowLayout.from_meta(model.meta)
    other = dataclasses.replace(bank, filters=bank.filters * 0.5)
    drive = mode4_drive
    with_modes = _collect(drive, vehicle, layout, bank=bank, bank_mode=2, mode_banks={4: (other, None)})
    as_own = _collect(drive, vehicle, layout, bank=other)
    plain = _collect(drive, vehicle, layout, bank=bank)
    n = layout.n_features - layout.templates
    assert len(with_modes) == len(plain) > 10
    np.testing.assert_array_equal(with_modes, as_own)
    np.testing.assert_array_equal(with_modes[:, :n], plain[:, :n])
    assert np.abs(with_modes[:, n:] - plain[:, n:]).max() > 0.1

    det = WindowDetector(DetectorConfig(), None, layout, bank=bank, bank_mode=2, mode_banks={4: (other, None)})
    with caplog.at_level("INFO", logger="onboard.detection.window"):
        det.set_damping_mode(3)
        det.set_damping_mode(2)
        det.set_damping_mode(3)
    assert caplog.text.count("no template bank for damping mode 3 (it has 2, 4)") == 1
    assert det._banks(3) == (bank, None) and det._banks(4) == (other, None) and det._banks(None) == (bank, None)


def test_a_bank_the_trees_could_not_read_is_refused(shipped):
    """Every mode's bank must have the model's bank's channels, families and windows; a file with mode
    banks must record the mode of its own."""
    model, bank, _ = shipped
    layout = WindowLayout.from_meta(model.meta)
    short = dataclasses.replace(bank, post=bank.post - 1,
                                filters=bank.filters[:, :, :-len(bank.channels)])
    with pytest.raises(ConfigError, match="damping mode 0's template bank: its channels, families, window"):
        WindowDetector(DetectorConfig(), model, layout, bank=bank, bank_mode=2, mode_banks={0: (short, None)})
    with pytest.raises(ConfigError, match="rear-axle bank: the model has no bank here, the mode has one"):
        check_like(None, bank, "rear-axle bank")
    check_like(bank, dataclasses.replace(bank, filters=bank.filters * 2), "fine")
    assert bank_mode({}) is None and bank_mode({"bank.damping_mode": "3"}) == 3
    with pytest.raises(ConfigError, match="bad bank.damping_mode 'soft'"):
        bank_mode({"bank.damping_mode": "soft"})


def test_a_model_file_with_banks_per_mode_loads_and_runs(vehicle, shipped, tmp_path):
    """Banks stored per mode (``mode{M}.bank.``) come back as they were, and the detector is built with
    them and the mode of the model's own bank; a file holding mode banks but no ``bank.damping_mode``
    is refused by name, and one holding none runs its one bank in every mode, as models always did."""
    model, bank, _ = shipped
    plain = _plain_model(tmp_path)
    arrs = read_arrays(plain)
    other = dataclasses.replace(bank, filters=bank.filters * 0.5)
    out = tmp_path / "modes.npz"
    write_arrays(out, with_meta(arrs | mode_bank_arrays(4, other, None), {"bank.damping_mode": "2"}, where="test"))
    got = read_mode_banks(read_arrays(out))
    assert list(got) == [4] and got[4][1] is None
    np.testing.assert_array_equal(got[4][0].filters, other.filters.astype(np.float32))
    det = make_detector(dataclasses.replace(DetectorConfig(), decision="learned", model=str(out)), vehicle, "jdp")
    assert isinstance(det, WindowDetector) and det.bank_mode == 2 and list(det.mode_banks) == [4]
    assert load_models(out)["decide"].meta["threshold"] == model.meta["threshold"]

    no_mode = tmp_path / "no-mode.npz"
    write_arrays(no_mode, arrs | mode_bank_arrays(4, other, None))
    with pytest.raises(ConfigError, match="records no bank.damping_mode"):
        make_detector(dataclasses.replace(DetectorConfig(), decision="learned", model=str(no_mode)), vehicle, "jdp")
    det = make_detector(dataclasses.replace(DetectorConfig(), decision="learned", model=str(plain)), vehicle, "jdp")
    assert isinstance(det, WindowDetector) and det.bank_mode is None and not det.mode_banks
    assert det._banks(0) == (det.bank, None)


def test_fit_bank_builds_banks_per_damping_mode_and_keeps_or_drops_the_others(vehicle, tmp_path, caplog):
    """``sim fit-bank --modes``: banks built in the listed modes (here small ones: one speed bin, one
    template per family, one phase), each from drives in that mode, the model's own bank kept where the
    car's default mode is not listed.  Another car's own bank drops the first car's mode banks, and a
    mode bank is not added beside another car's own bank.  Bad --modes are refused by name."""
    from onboard.cli import main
    from onboard.detection.templates import FAMILIES
    from replay.sim.fit_bank import fit_bank
    from replay.sim.template_bank import template_features
    one_each = [next(f for f in template_features() if f[0] == fam) for fam in FAMILIES]
    small = dict(progress=False, speeds=(12.5,), features=one_each, phases_s=(0.0,), noise_s=30.0)
    from replay.sim.rethreshold import set_mode_threshold
    sedan = tmp_path / "sedan.npz"
    plain = _plain_model(tmp_path)
    set_mode_threshold(plain, 4, 0.55)                  # chosen for the sedan's mode-4 bank: it stays with it
    changes = fit_bank(plain, vehicle, sedan, modes=(4,), **small)
    assert read_meta(sedan)["threshold.mode4"] == "0.55"
    assert changes["bank.damping_mode"] == "2" and changes["bank.modes"] == "2,4"
    assert changes["bank.cs_ns_per_m"] == ",".join(f"{c:g}" for c in vehicle.damping_modes_ns_per_m)
    own = _load(SHIPPED_MODEL)[1]
    models, bank, _, modes = _load(sedan)
    assert bank is not None and own is not None
    np.testing.assert_array_equal(bank.filters, own.filters)            # the model's own bank, kept
    assert list(modes) == [4] and modes[4][0].speeds.tolist() == [12.5]
    assert read_meta(sedan).get("bank.vehicle") == read_meta(SHIPPED_MODEL).get("bank.vehicle")   # not rebuilt

    hatch = dataclasses.replace(vehicle, name="hatch", unsprung_mass_kg=34.0)
    with pytest.raises(ConfigError, match="built for vehicle 'midsize-sedan' .* not for 'hatch'"):
        fit_bank(sedan, hatch, tmp_path / "no.npz", modes=(4,), **small)
    assert not (tmp_path / "no.npz").exists()
    changes = fit_bank(sedan, hatch, tmp_path / "hatch.npz", **small)
    assert changes["bank.vehicle"] == "hatch" and changes["bank.modes"] == "2"
    assert not _load(tmp_path / "hatch.npz")[3]                        # the sedan's mode-4 bank is gone
    assert not any(k.startswith("threshold.mode") for k in read_meta(tmp_path / "hatch.npz"))   # and its threshold

    for bad in ("7", "soft", ","):
        caplog.clear()
        assert main(["sim", "fit-bank", str(SHIPPED_MODEL), "--vehicle", str(SEDAN_FILE),
                     "--out", str(tmp_path / "x.npz"), "--modes", bad]) == 2
        assert "--modes" in caplog.text and repr(bad) in caplog.text
    assert not (tmp_path / "x.npz").exists()


def test_a_damping_mode_can_have_its_own_threshold(vehicle, mode4_drive, tmp_path, caplog):
    """``threshold.mode{M}`` (``sim set-threshold --mode M --threshold P``): a candidate found in mode M
    is accepted at that mode's threshold, in other modes at the model's; a threshold given in the
    config overrides every mode's.  Bad values are refused by name."""
    from onboard.cli import main
    from replay.sim.rethreshold import set_mode_threshold
    out = tmp_path / "m.npz"
    set_mode_threshold(_plain_model(tmp_path), 4, 0.2, out)
    set_mode_threshold(out, 0, 0.9)
    meta = read_meta(out)
    assert meta["threshold.mode4"] == "0.2" and meta["threshold.mode0"] == "0.9"
    assert "was none" in meta["threshold.mode4_from"]
    frames = list(drive_frames(mode4_drive))

    def accepted(model_threshold: float) -> tuple[int, list[float]]:
        cfg = dataclasses.replace(PipelineConfig(), detector=dataclasses.replace(
            DetectorConfig(), decision="learned", model=str(out), model_threshold=model_threshold))
        pipe = OnboardPipeline(vehicle, cfg)
        det = pipe.detector
        assert isinstance(det, WindowDetector)
        det.judged = []
        replay_frames(frames, vehicle, cfg, make_tracker(vehicle, cfg), pipeline=pipe)
        return det.stats.accepted, [j.p for j in det.judged]

    n, ps = accepted(0.0)                                   # the model's: mode 4's own threshold
    assert n == sum(p >= 0.2 for p in ps)
    # mode 4's threshold below every candidate of this drive's the model judged: all are accepted,
    # more than at the model's own threshold
    low = max(0.01, float(np.floor(min(ps) * 100.0) / 100.0))
    set_mode_threshold(out, 4, low)
    n, ps = accepted(0.0)
    assert n == sum(p >= low for p in ps) > sum(p >= float(meta["threshold"]) for p in ps)
    n, ps = accepted(0.6)                                   # given in the config: every mode
    assert n == sum(p >= 0.6 for p in ps)

    with pytest.raises(ConfigError, match="--threshold must be in"):
        set_mode_threshold(out, 4, 1.5)
    bad = tmp_path / "bad.npz"
    write_arrays(bad, with_meta(read_arrays(out), {"threshold.mode3": "high"}, where="test"))
    with pytest.raises(ConfigError, match="threshold.mode3 must be in"):
        make_detector(dataclasses.replace(DetectorConfig(), decision="learned", model=str(bad)), vehicle, "jdp")
    caplog.clear()
    assert main(["sim", "set-threshold", str(out), "--mode", "4"]) == 2
    assert "--mode M with --threshold P" in caplog.text


#: every shipped model and the car it was trained for
SHIPPED = [("window_jdp.npz", "midsize-sedan.toml"), ("window_jdp_fl.npz", "midsize-sedan-fl.toml"),
           ("window_jdp_front.npz", "midsize-sedan-front.toml"),
           ("window_jdp_4corner.npz", "midsize-sedan-4corner.toml")]


def test_every_shipped_model_is_among_those_checked_for_banks_in_every_mode():
    """A model added to the package without being listed here would escape the test below."""
    from onboard.detection.select import shipped_models
    assert sorted(p.name for p in shipped_models()) == sorted(name for name, _ in SHIPPED)


@pytest.mark.parametrize("model_name, car_file", SHIPPED)
def test_the_models_trained_over_the_modes_have_a_bank_and_a_threshold_for_every_damping_mode(model_name, car_file):
    """Every shipped model (the default car's, the thesis's sensor set's (FL), the front car's and the
    four-corner car's) holds its own bank (mode 2, the car's default) and one for each other mode, each
    made from drives in that mode (so each differs from the others); its trees were trained on drives in
    every mode, and each mode has the threshold chosen out of fold on its own drives; the runtime picks
    that model for its car and runs with those thresholds.  Every shipped model records its bank's mode."""
    from onboard.detection.select import MODELS_DIR, shipped_models
    from onboard.vehicle import load_vehicle
    car = load_vehicle(SEDAN_FILE.parent / car_file)
    path = MODELS_DIR / model_name
    models, bank, _, modes = _load(path)
    meta = models["decide"].meta
    assert bank is not None and bank_mode(meta) == car.default_mode == 2
    assert sorted(modes) == [m for m in range(car.n_modes) if m != 2] and meta["bank.modes"] == "0,1,2,3,4"
    norms = [bank.norms] + [modes[m][0].norms for m in sorted(modes)]
    for a in range(len(norms)):
        for b in range(a + 1, len(norms)):
            assert np.abs(norms[a] - norms[b]).max() > 0.02 * norms[a].max()
    det = make_detector(DetectorConfig(), car, "jdp")
    assert isinstance(det, WindowDetector) and det.model.meta["training.vehicle"] == car.name
    assert sorted(det.mode_thresholds) == [0, 1, 2, 3, 4]
    assert all(0.0 < t < 1.0 for t in det.mode_thresholds.values())
    assert set(meta["training.damping_modes"].split(",")) == {"0", "1", "2", "3", "4"}
    assert all(meta[f"threshold.mode{m}_from"].startswith("out of fold") for m in range(5))
    for other in shipped_models():
        assert bank_mode(read_meta(other)) == 2


def test_a_car_with_other_dampers_is_judged_with_the_banks_of_the_nearest_c_s(vehicle, caplog):
    """The default model records the c_s of the sedan's modes its banks were built in; a car whose
    modes are other dampers gets, for each of its modes, the bank (and threshold) of the sedan's mode
    nearest in c_s, and the log says which; the sedan itself gets each mode's own."""
    from onboard.detection.modebanks import bank_cs, bank_modes_for
    sedan_cs = dict(enumerate(vehicle.damping_modes_ns_per_m))
    assert bank_modes_for([1400.0, 2000.0, 3500.0, 4400.0], range(5), sedan_cs) == {0: 0, 1: 1, 2: 3, 3: 4}
    assert bank_modes_for([1400.0, 2000.0, 3000.0], [0, 2], None) == {0: 0, 2: 2}
    car = dataclasses.replace(vehicle, name="other-dampers", damping_modes_ns_per_m=(1400.0, 2000.0, 3500.0, 4400.0))
    with caplog.at_level("INFO", logger="onboard.detection.select"):
        det = make_detector(DetectorConfig(), car, "jdp")
    assert isinstance(det, WindowDetector) and det.mode_map == {0: 0, 1: 1, 2: 3, 3: 4}
    assert "0->0, 1->1, 2->3, 3->4" in caplog.text
    det.set_damping_mode(2)
    assert det._damping_mode == 3 and det._banks(det._damping_mode) == det.mode_banks[3]
    own = make_detector(DetectorConfig(), vehicle, "jdp")
    assert isinstance(own, WindowDetector) and own.mode_map == {m: m for m in range(vehicle.n_modes)}
    assert bank_cs({}) is None
    for bad in ("soft", "1500,-1", ""):
        with pytest.raises(ConfigError, match="bad bank.cs_ns_per_m"):
            bank_cs({"bank.cs_ns_per_m": bad})
