"""Training the learned decision over the car's damping modes (``v2c2v sim train-detector
--damping-modes``): each drive in a mode, its candidates scored with that mode's template bank, a
threshold per mode chosen out of fold on that mode's drives."""
from __future__ import annotations

import dataclasses
from itertools import product
from pathlib import Path

import numpy as np
import pytest

from onboard.config import PipelineConfig
from onboard.detection.modebanks import mode_thresholds
from onboard.detection.select import SHIPPED_MODEL, _load
from onboard.detection.trees import read_arrays, read_meta, with_meta, write_arrays
from onboard.detection.window import WindowLayout
from onboard.errors import ConfigError
from replay.sim.train_detector import (RENDERINGS, DriveCandidates, collect_drive, drive_mode, drive_mode_banks,
                                       mode_figures, parse_damping_modes, training_spec)


def test_training_drives_take_the_damping_modes_in_turn_meeting_every_plant_class_and_rendering(vehicle):
    """Modes go in blocks of one recipe period (12 drives: two plants, three road classes, two
    renderings), so every listed mode meets each of their 12 combinations, and a mode listed twice
    gets twice the drives; without modes every drive is in the car's default mode, as before."""
    modes = (0, 1, 2, 3, 4, 2)
    specs = [training_spec(k, 1000, 60.0, RENDERINGS, damping_modes=modes) for k in range(72 * 2)]
    seen: dict[int, set] = {m: set() for m in set(modes)}
    for k, s in enumerate(specs):
        assert s.damping_mode == drive_mode(k, modes, RENDERINGS) == modes[(k // 12) % 6]
        seen[s.damping_mode].add((k % 2, s.road_class, s.pothole_model))
    every = set(product((0, 1), "ABC", RENDERINGS))
    assert all(combos == every for combos in seen.values())
    counts = np.bincount([s.damping_mode for s in specs])
    assert counts.tolist() == [24, 24, 48, 24, 24]
    assert training_spec(3, 1000, 60.0).damping_mode is None and drive_mode(3, ()) is None
    assert [drive_mode(k, (0, 4), ("envelope",), "A") for k in range(6)] == [0, 0, 4, 4, 0, 0]  # blocks of 2


def test_damping_modes_are_parsed_in_order_and_bad_ones_refused(vehicle, tmp_path, caplog):
    from onboard.cli import main
    assert parse_damping_modes(None, vehicle) == ()
    assert parse_damping_modes("all", vehicle) == (0, 1, 2, 3, 4)
    assert parse_damping_modes("2,0,2", vehicle) == (2, 0, 2)
    for bad in ("5", "-1", "x", "", "1,,2"):
        with pytest.raises(ValueError, match="--damping-modes"):
            parse_damping_modes(bad, vehicle)
    caplog.clear()
    assert main(["sim", "train-detector", "--damping-modes", "7", "--out", str(tmp_path / "m.npz")]) == 2
    assert "damping modes 0 to 4" in caplog.text and not (tmp_path / "m.npz").exists()


def test_the_modes_banks_come_from_a_model_that_holds_each_or_are_refused_by_name(vehicle, tmp_path):
    """--bank-from: the shipped default model holds a bank for every mode, so any list is served from
    it (the default mode's is the model's own); a model without a listed mode's bank is refused with
    the command that builds it, and one whose own bank is of another mode is refused too."""
    _, bank, rear, held = _load(SHIPPED_MODEL)
    got = drive_mode_banks((0, 2, 4), vehicle, bank, rear, str(SHIPPED_MODEL))
    assert sorted(got) == [0, 4] and got[4][0] is not None and got[4][1] is None
    np.testing.assert_array_equal(got[4][0].filters, held[4][0].filters)
    assert drive_mode_banks((2,), vehicle, bank, rear, str(SHIPPED_MODEL)) == {}
    assert drive_mode_banks((0, 4), vehicle, None, None, str(SHIPPED_MODEL)) == {}     # no templates: no banks
    arrs = {k: v for k, v in read_arrays(SHIPPED_MODEL).items() if not k.startswith("mode4.")}
    lacking = tmp_path / "lacking.npz"
    write_arrays(lacking, arrs)
    with pytest.raises(ConfigError, match=r"no template bank for damping modes 4 \(`v2c2v sim fit-bank"):
        drive_mode_banks((0, 4), vehicle, bank, rear, str(lacking))
    other = tmp_path / "other.npz"
    write_arrays(other, with_meta(read_arrays(SHIPPED_MODEL), {"bank.damping_mode": "3"}, where="test"))
    with pytest.raises(ConfigError, match="built in damping mode 3, not vehicle"):
        drive_mode_banks((0, 4), vehicle, bank, rear, str(other))


def test_a_training_drive_in_a_mode_is_scored_with_that_modes_bank(vehicle):
    """A drive in mode 4 collected with the modes' banks: its candidates carry mode 4, and their
    features are those mode 4's bank gives as the model's own (not the mode-2 bank's)."""
    _, bank, rear, held = _load(SHIPPED_MODEL)
    lay = WindowLayout.from_meta(read_meta(SHIPPED_MODEL))
    spec = dataclasses.replace(training_spec(0, 7000, 40.0), damping_mode=4)
    cfg = PipelineConfig()
    with_modes = collect_drive(spec, vehicle, vehicle, cfg, lay, bank, mode_banks={4: held[4]})
    as_own = collect_drive(spec, vehicle, vehicle, cfg, lay, held[4][0])
    mode2 = collect_drive(spec, vehicle, vehicle, cfg, lay, bank)
    assert with_modes.damping_mode == 4 and len(with_modes.s) > 10
    np.testing.assert_array_equal(with_modes.X, as_own.X)
    assert np.abs(with_modes.X - mode2.X).max() > 0.1


def _drive(seed: int, mode: int | None, p_true: float, p_false: float) -> tuple[DriveCandidates, np.ndarray]:
    lay = WindowLayout()
    d = DriveCandidates(seed, s=np.array([100.0, 300.0]), X=np.zeros((2, lay.n_features)),
                        truth_s=np.array([100.0]), truth_kind=["small_pothole_left"], damping_mode=mode)
    return d, np.array([p_true, p_false])


def test_each_mode_gets_the_threshold_its_own_drives_need_out_of_fold():
    """In a soft mode true anomalies score low, in a stiff one false ones score high: each mode's
    threshold is the lowest reaching the target on its own drives, stored where the runtime reads it;
    drives of one mode get none (the model's threshold is theirs)."""
    pairs = [_drive(1, 0, 0.30, 0.20), _drive(2, 0, 0.35, 0.10), _drive(3, 4, 0.90, 0.60), _drive(4, 4, 0.80, 0.55)]
    drives, probs = [d for d, _ in pairs], [p for _, p in pairs]
    figs = mode_figures(drives, probs, WindowLayout(), 0.99)
    assert figs["threshold.mode0"] == "0.21" and figs["threshold.mode4"] == "0.61"
    assert figs["oof_mode0"] == "0.21:1.0000:1.0000:2" and "2 training drives in mode 4" in figs["threshold.mode4_from"]
    assert mode_thresholds(figs) == {0: 0.21, 4: 0.61}
    assert mode_figures(drives[:2], probs[:2], WindowLayout(), 0.99) == {}
    old = [dataclasses.replace(d, damping_mode=None) for d in drives]       # caches from before modes
    assert mode_figures(old, probs, WindowLayout(), 0.99) == {}


def test_without_a_source_the_modes_banks_are_built_like_the_models_own(vehicle, caplog):
    """No --bank-from: each other listed mode's bank is built by simulating the car in that mode, with
    the own bank's channels, windows and noise classes (here small: one speed bin, one template per
    family, one phase), so it differs from a bank built the same way in the default mode."""
    from onboard.detection.templates import FAMILIES
    from replay.sim.fit_bank import bank_like
    from replay.sim.template_bank import template_features
    _, bank, _, _ = _load(SHIPPED_MODEL)
    one_each = [next(f for f in template_features() if f[0] == fam) for fam in FAMILIES]
    small = dict(progress=False, speeds=(12.5,), features=one_each, phases_s=(0.0,), noise_s=30.0)
    with caplog.at_level("INFO", logger="replay.sim.train_detector"):
        got = drive_mode_banks((2, 4), vehicle, bank, None, None, **small)
    assert list(got) == [4] and got[4][1] is None and "damping mode 4" in caplog.text
    built = got[4][0]
    assert built.channels == bank.channels and (built.pre, built.post) == (bank.pre, bank.post)
    assert built.noise_classes == bank.noise_classes and built.speeds.tolist() == [12.5]
    default = bank_like(bank, vehicle, vehicle.default_mode, **small)
    assert np.abs(built.norms - default.norms).max() > 0.02 * default.norms.max()
