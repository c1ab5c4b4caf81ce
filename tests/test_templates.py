"""Whitened matched filters of the learned decision (onboard/detection/templates.py, replay/sim/template_bank.py)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from onboard.config import PipelineConfig
from onboard.detection.templates import FAMILIES, TemplateBank
from onboard.detection.window import WindowDetector, WindowLayout
from onboard.errors import ConfigError

PRE, POST = 3, 6


def zero_mean(h: np.ndarray) -> np.ndarray:
    return h - h.mean(axis=0)


def toy_bank(rng: np.random.Generator, C: int = 2) -> tuple[TemplateBank, list[np.ndarray]]:
    """Σ = I, scale 1: the filters are the templates themselves; two small-left, one manhole-left."""
    H = [zero_mean(rng.normal(size=(PRE + POST, C))) for _ in range(3)]
    F = np.stack([h.ravel() for h in H])[None]
    bank = TemplateBank(tuple(f"c{j}" for j in range(C)), np.array([10.0]), np.ones((1, C)), F,
                        np.einsum("btd,btd->bt", F, F), ("small_left", "small_left", "manhole_left"),
                        PRE, POST, -2, 2)
    return bank, H


def test_a_template_in_the_signal_scores_its_family_by_its_energy():
    rng = np.random.default_rng(1)
    bank, H = toy_bank(rng)
    K, k = 60, 30
    t = 100.0 + 0.01 * np.arange(K)
    for which, fam in ((0, "small_left"), (2, "manhole_left")):
        ch = np.zeros((K, 2))
        ch[k - PRE + 1:k + POST + 1] = 2.0 * H[which]       # placed one sample late: a shift finds it
        f = bank.features(t, ch, np.array([], np.intp), k, 10.0)
        assert len(f) == bank.n_features == len(FAMILIES)
        e = 4.0 * float(H[which].ravel() @ H[which].ravel())
        assert f[FAMILIES.index(fam)] == pytest.approx(np.log1p(e), rel=1e-9)
        other = "manhole_left" if fam == "small_left" else "small_left"
        assert f[FAMILIES.index(other)] < f[FAMILIES.index(fam)]
        assert all(f[FAMILIES.index(x)] == 0.0 for x in FAMILIES if x not in ("small_left", "manhole_left"))
    # the sign matters: a template upside down is not that feature (α ≥ 0)
    ch = np.zeros((K, 2))
    ch[k - PRE:k + POST] = -2.0 * H[2]
    assert bank.features(t, ch, np.array([], np.intp), k, 10.0)[FAMILIES.index("manhole_left")] < np.log1p(
        4.0 * float(H[2].ravel() @ H[2].ravel())) / 2


def test_deflections_enter_as_rates_and_missing_rows_repeat_the_edge():
    rng = np.random.default_rng(2)
    bank, H = toy_bank(rng)
    K, k = 80, 40
    t = 100.0 + 0.01 * np.arange(K)
    ch = np.zeros((K, 2))
    ch[k - PRE:k + POST] = H[0]
    ch[:, 0] = np.cumsum(ch[:, 0]) * 0.01                # channel 0 is a deflection (m)
    rate = ch.copy()
    rate[:, 0] = np.gradient(ch[:, 0], 0.01)             # ... which the bank takes as its rate (m/s)
    f_rate = bank.features(t, rate, np.array([], np.intp), k, 10.0)
    f_defl = bank.features(t, ch, np.array([0], np.intp), k, 10.0)
    np.testing.assert_allclose(f_defl, f_rate, rtol=1e-9)
    assert f_defl[0] > 0.5
    # a candidate at the first or last row: edge-padded, finite
    for kk in (0, K - 1):
        assert np.all(np.isfinite(bank.features(t, ch, np.array([0], np.intp), kk, 10.0)))
    assert bank.rows_after == 2 + POST and bank.rows_before == PRE + 2 + 1


def test_bank_storage_round_trip_and_refusals():
    rng = np.random.default_rng(3)
    bank, _ = toy_bank(rng)
    arrs = bank.to_arrays()
    back = TemplateBank.from_arrays(arrs)
    assert back.channels == bank.channels and back.families == bank.families
    np.testing.assert_allclose(back.filters, bank.filters, rtol=1e-6)
    assert TemplateBank.from_arrays({}) is None
    bad = dict(arrs, **{"bank.norms": -arrs["bank.norms"]})
    with pytest.raises(ConfigError, match="template bank"):
        TemplateBank.from_arrays(bad)
    with pytest.raises(ConfigError, match="template bank"):
        TemplateBank.from_arrays({k: v for k, v in arrs.items() if k != "bank.window"})
    # the layout must say the scores are there, and on the bank's channels
    cfg = PipelineConfig().detector
    with pytest.raises(ConfigError, match="template scores"):
        WindowDetector(cfg, None, WindowLayout(channels=("c0", "c1")), bank=bank)
    with pytest.raises(ConfigError, match="channels"):
        WindowDetector(cfg, None, WindowLayout(channels=("c1", "c0"), templates=len(FAMILIES)), bank=bank)
    WindowDetector(cfg, None, WindowLayout(channels=("c0", "c1"), templates=len(FAMILIES)), bank=bank)


def test_a_bank_of_two_noise_groups_gives_each_groups_family_scores_over_its_own_scale():
    """Two groups (the same responses whitened against two roads): the combined bank stores group 1's
    filters over group 0's channel scale, and its 16 scores are those of the two banks apart."""
    rng = np.random.default_rng(7)
    a, _ = toy_bank(rng)
    s1 = np.array([[2.0, 0.5]])                                   # group 1's channel RMS
    f1 = rng.normal(size=a.filters.shape)
    b = TemplateBank(a.channels, a.speeds, s1, f1, a.norms * 1.7, a.families, PRE, POST, -2, 2)
    folded = (f1.reshape(1, 3, PRE + POST, 2) * (a.scale / s1)[:, None, None, :]).reshape(f1.shape)
    both = TemplateBank(a.channels, a.speeds, a.scale, np.concatenate([a.filters, folded], axis=1),
                        np.concatenate([a.norms, b.norms], axis=1), a.families * 2, PRE, POST, -2, 2,
                        (0, 0, 0, 1, 1, 1), ("B", "C"))
    assert both.n_features == 2 * len(FAMILIES) == 2 * a.n_features
    K, k = 60, 30
    t = 100.0 + 0.01 * np.arange(K)
    ch = rng.normal(size=(K, 2))
    got = both.features(t, ch, np.array([0], np.intp), k, 10.0)
    want = np.concatenate([a.features(t, ch, np.array([0], np.intp), k, 10.0),
                           b.features(t, ch, np.array([0], np.intp), k, 10.0)])
    np.testing.assert_allclose(got, want, rtol=1e-9)
    assert got[len(FAMILIES):].max() > 0
    # stored and read back with its groups; a file without groups (written before them) is one group
    back = TemplateBank.from_arrays(both.to_arrays())
    assert back.groups == both.groups and back.noise_classes == ("B", "C") and back.n_features == 16
    old = {k: v for k, v in a.to_arrays().items() if not k.endswith(("groups", "noise_classes"))}
    old_bank = TemplateBank.from_arrays(old)
    assert old_bank.n_features == len(FAMILIES) and old_bank.noise_classes == ("B",)
    for groups in ((0, 0, 0, 2, 2, 2), (0, 1), (1, 1, 1, 1, 1, 1)):     # a group missing, or too few
        with pytest.raises(ConfigError, match="template bank"):
            dataclasses.replace(both, groups=groups)
    with pytest.raises(ConfigError, match="template bank"):
        dataclasses.replace(both, noise_classes=("B",))


def test_speed_bin_whitens_the_same_responses_against_each_road_class(vehicle):
    """speed_bin with two road classes: group 1 is what a bin whitened against the second class alone
    gives, carried over the first class's scale (the same drives: the simulator is seeded)."""
    from replay.sim.road import Feature
    from replay.sim.template_bank import speed_bin
    from replay.sim.train_detector import window_channels
    channels = window_channels(vehicle)
    feats = [("small_left", Feature("small_pothole_left", 0.0, 0.3, "left", -0.035, {"edge_m": 0.02}))]
    C = len(channels)
    sB, G, N, fams, groups = speed_bin(vehicle, channels, 15.0, 15, 30, 40.0, features=feats, road_classes=("B", "C"))
    sC, GC, NC, _, _ = speed_bin(vehicle, channels, 15.0, 15, 30, 40.0, features=feats, road_classes=("C",))
    assert fams == ["small_left"] * 2 and groups == [0, 1] and G.shape == (2, 45 * C)
    assert not np.allclose(sB, sC)                                 # class C shakes the car more
    np.testing.assert_allclose(G[1].reshape(45, C) / sB, GC[0].reshape(45, C) / sC, rtol=1e-9)
    np.testing.assert_allclose(N[1], NC[0], rtol=1e-12)


def test_a_candidate_cache_is_not_reused_under_another_bank(tmp_path):
    """The trainer's cache key holds a digest of the bank's arrays: candidates collected with one bank
    are refused (collected afresh) under a bank whose filters differ by one value."""
    import pickle
    from replay.sim.train_detector import bank_digest, read_cache
    a, _ = toy_bank(np.random.default_rng(5))
    b_filters = a.filters.copy()
    b_filters[0, 0, 0] += 1e-3
    b = TemplateBank(a.channels, a.speeds, a.scale, b_filters, a.norms, a.families, a.pre, a.post, a.lag_lo, a.lag_hi)
    assert bank_digest(a) == bank_digest(toy_bank(np.random.default_rng(5))[0]) != bank_digest(b) and bank_digest(None) == ""
    # a one-group class B bank keeps the digest of the days before groups (their caches stay valid); a
    # second group is another bank
    import hashlib
    h = hashlib.sha256()
    for k, arr in sorted(a.to_arrays().items()):
        if not k.endswith(("groups", "noise_classes", "axle_offset_m")):
            h.update(k.encode())
            h.update(np.ascontiguousarray(arr).tobytes())
    assert bank_digest(a) == bank_digest(dataclasses.replace(a, noise_classes=("B",))) == h.hexdigest()[:16]
    two = TemplateBank(a.channels, a.speeds, a.scale, np.concatenate([a.filters, a.filters], axis=1),
                       np.concatenate([a.norms, a.norms], axis=1), a.families * 2, a.pre, a.post, a.lag_lo,
                       a.lag_hi, (0,) * 3 + (1,) * 3, ("B", "C"))
    assert bank_digest(two) != bank_digest(a)
    path = tmp_path / "c.pkl"
    with open(path, "wb") as f:
        pickle.dump((("drives", bank_digest(a)), ["candidates"]), f)
    assert read_cache(path, ("drives", bank_digest(a))) == ["candidates"]
    assert read_cache(path, ("drives", bank_digest(b))) is None


def test_built_bank_tells_a_small_pothole_from_a_sunk_manhole(vehicle):
    """The bank from the simulator, at 15 m/s: at the true arrival, a small pothole's signals score
    higher on small potholes than on manholes, a sunk manhole's the other way round, on a class B road
    with the sensor noise and bias of the suite (other seeds than the bank's)."""
    from replay.sim.drive import DriveSpec, simulate_drive
    from replay.sim.road import Feature
    from replay.sim.template_bank import build_bank, pipeline_rows
    from replay.sim.train_detector import window_channels
    channels = window_channels(vehicle)
    bank = build_bank(vehicle, channels, speeds=(15.0,), progress=False)
    assert bank.channels == channels and set(bank.families) == set(FAMILIES)
    assert bank.noise_classes == ("B",) and bank.n_features == len(FAMILIES)
    lay = WindowLayout(channels=channels)
    margin = {}
    for kind, f in (("small", Feature("small_pothole_left", 80.0, 0.3, "left", -0.035, {"edge_m": 0.02})),
                    ("manhole", Feature("manhole", 80.0, 0.7, "left", -0.012, {"edge_m": 0.25}))):
        diffs = []
        for seed in (11, 12, 13):
            r = simulate_drive(DriveSpec(duration_s=9.0, seed=seed, speed_mps=15.0, road_class="B", features=[f]),
                               vehicle, vehicle)
            t, ch = pipeline_rows(r, vehicle, channels)          # what the decision is handed, tick by tick
            k = int(np.searchsorted(t, r.truth_features[0]["time"])) + 3   # ŵ peaks a few ticks on
            x = bank.features(t, ch, lay.defl_columns, k, 15.0)
            diffs.append(x[FAMILIES.index("small_left")] - x[FAMILIES.index("manhole_left")])
        margin[kind] = float(np.mean(diffs))
    assert margin["small"] > 0.0 > margin["manhole"], margin


def test_bank_keeps_a_small_pothole_off_its_phase_and_speed_where_one_full_window_at_one_phase_does_not(vehicle):
    """A whitened filter is sharp: built at one arrival phase on a window that holds the rear axle's hit
    too, it keeps little of a small pothole's score half a tick (5 ms) off that phase or 1 m/s off the
    bin's speed (the rear hit's delay, wheelbase / speed, moves; the road's own front-to-rear echo, which
    the whitening leans on, moves with it).  The shipped recipe (templates at four phases, windows ending
    before the rear axle's hit at the bin's top speed) keeps most of it.  Noise-free drives on a class A
    road; the family score is log(1 + explained energy), so the energies are compared."""
    from replay.sim.road import Feature
    from replay.sim.template_bank import build_bank, pipeline_rows, steady_drive
    from replay.sim.train_detector import window_channels
    channels = window_channels(vehicle)
    pothole = Feature("small_pothole_left", 0.0, 0.3, "left", -0.035, {"edge_m": 0.02})
    feats = [("small_left", pothole)]
    kw = dict(speeds=(12.5, 15.0), progress=False, features=feats, noise_s=120.0, road_classes=("B",))
    shipped = build_bank(vehicle, channels, **kw)
    single = build_bank(vehicle, channels, phases_s=(0.0,), front_only=False, **kw)
    assert shipped.filters.shape[1] == 4 and single.filters.shape[1] == 1
    lay = WindowLayout(channels=channels)
    j = FAMILIES.index("small_left")

    def energy(bank, speed, phase_s):
        x0 = 75.0 + speed * phase_s        # met 5 s into the drive at 15 m/s (at 16 m/s 7.5 ms off that phase too)
        r = steady_drive(vehicle, speed, "A", [dataclasses.replace(pothole, x_start_m=x0)], False, x0 / speed + 2.0)
        t, ch = pipeline_rows(r, vehicle, channels)
        k = int(np.searchsorted(t, r.truth_features[0]["time"])) + 3
        return float(np.expm1(bank.features(t, ch, lay.defl_columns, k, speed)[j]))

    on_grid = {b: energy(bank, 15.0, 0.0) for b, bank in (("shipped", shipped), ("single", single))}
    kept = {(speed, phase): (energy(single, speed, phase) / on_grid["single"],
                             energy(shipped, speed, phase) / on_grid["shipped"])
            for speed, phase in ((15.0, 0.005), (16.0, 0.0), (16.0, 0.005))}
    print(kept)
    assert all(k_single < 0.7 and k_shipped > 0.8 for k_single, k_shipped in kept.values()), kept


def test_build_bank_refuses_bad_speeds_phases_and_road_classes(vehicle):
    from replay.sim.template_bank import build_bank
    for kw in (dict(speeds=()), dict(speeds=(15.0, 12.5)), dict(speeds=(0.0,)), dict(phases_s=()),
               dict(phases_s=(0.0, 0.01)), dict(phases_s=(-0.001,)), dict(road_classes=()),
               dict(road_classes=("X",)), dict(road_classes=("B", "B")), dict(defl_delay_s=0.01),
               dict(defl_delay_s=-0.001)):
        with pytest.raises(ValueError, match="template bank"):
            build_bank(vehicle, ("SuspDeflFL",), progress=False, **kw)


def test_a_bank_for_late_deflections_moves_the_deflection_channels_only(vehicle):
    """The responses of a car whose deflections are sampled 5 ms after its body sensors: the body
    channels' response is the same (up to a tick: the later deflection message moves the tick grid's
    phase), the deflections' (sampled half a tick later) is another."""
    from replay.sim.road import Feature
    from replay.sim.template_bank import responses
    from replay.sim.train_detector import window_channels
    channels = window_channels(vehicle)
    pothole = Feature("small_pothole_left", 0.0, 0.3, "left", -0.035, {"edge_m": 0.02})
    h0, = responses(vehicle, channels, 15.0, [pothole], 15, 20)
    h5, = responses(vehicle, channels, 15.0, [pothole], 15, 20, defl_delay_s=0.005)
    defl = [i for i, c in enumerate(channels) if c.startswith("SuspDefl")]
    body = [i for i, c in enumerate(channels) if c in ("BodyAccelZ", "RollRate")]
    assert defl and body
    shifts = [s for s in (-1, 0, 1) if np.allclose(np.roll(h0[:, body], s, axis=0)[2:-2], h5[2:-2, body], atol=1e-9)]
    assert len(shifts) == 1
    moved = np.roll(h0[:, defl], shifts[0], axis=0)[2:-2]
    assert np.abs(moved - h5[2:-2, defl]).max() > 0.05 * np.abs(h0[:, defl]).max()


def test_a_rear_axle_bank_is_stored_checked_and_judged_once_the_rear_axle_is_past(vehicle):
    """A rear-axle bank: stored with its axle offset (files without one are front-axle banks), refused
    by a layout that does not count its scores or on channels the layout lacks; in a drive its scores
    come after the front bank's and change nothing before them, and each candidate waits until the
    rows the rear bank reads (one wheelbase on) are in."""
    from onboard.pipeline import OnboardPipeline
    from onboard.replay_run import make_tracker, replay_frames
    from replay.logs import drive_frames
    from replay.sim.drive import simulate_drive
    from replay.sim.train_detector import training_spec
    bank, _ = toy_bank(np.random.default_rng(7))
    rear = dataclasses.replace(bank, axle_offset_m=2.5)
    arrs = rear.to_arrays("rear_bank.")
    assert TemplateBank.from_arrays(arrs, prefix="rear_bank.").axle_offset_m == 2.5
    assert TemplateBank.from_arrays({k: v for k, v in arrs.items() if not k.endswith("axle_offset_m")},
                                    prefix="rear_bank.").axle_offset_m == 0.0
    with pytest.raises(ConfigError, match="template bank"):
        dataclasses.replace(bank, axle_offset_m=-1.0)
    cfg = PipelineConfig().detector
    lay = WindowLayout(channels=("c0", "c1"), templates=len(FAMILIES), rear_templates=len(FAMILIES))
    with pytest.raises(ConfigError, match="rear-axle"):
        WindowDetector(cfg, None, WindowLayout(channels=("c0", "c1"), templates=len(FAMILIES)), bank=bank, rear_bank=rear)
    with pytest.raises(ConfigError, match="rear-axle"):
        WindowDetector(cfg, None, lay, bank=bank, rear_bank=dataclasses.replace(rear, channels=("c0", "c9")))
    with pytest.raises(ConfigError, match="rear-axle"):
        WindowDetector(cfg, None, lay, bank=bank, rear_bank=bank)          # no offset: not a rear bank
    # on a drive: the default car's channels, a toy bank on its SuspDeflRL alone
    from replay.sim.train_detector import window_channels
    ch = window_channels(vehicle)
    rl = TemplateBank(("SuspDeflRL",), np.array([15.0]), np.ones((1, 1)),
                      np.ones((1, 1, PRE + POST)), np.array([[float(PRE + POST)]]), ("small_left",), PRE, POST, -2, 2,
                      axle_offset_m=vehicle.wheelbase_m)
    sim = simulate_drive(training_spec(0, 7000, 30.0), vehicle, vehicle)
    frames = drive_frames(sim)

    def collect(layout, rear_bank):
        det = WindowDetector(cfg, None, layout, rear_bank=rear_bank)
        seen = []
        orig = det._judge

        def judge(c):
            seen.append((c, det._s_now))
            return orig(c)
        det._judge = judge
        pipe = OnboardPipeline(vehicle, PipelineConfig(), detector=det)
        replay_frames(frames, vehicle, PipelineConfig(), make_tracker(vehicle, PipelineConfig()), pipeline=pipe)
        pipe.finish(frames[-1].timestamp)
        return det, seen
    plain, _ = collect(WindowLayout(channels=ch), None)
    with_rear, seen = collect(WindowLayout(channels=ch, rear_templates=len(FAMILIES)), rl)
    a = np.array([c.features for c in plain.collected])
    b = np.array([c.features for c in with_rear.collected])
    assert len(a) > 5 and b.shape == (len(a), a.shape[1] + len(FAMILIES))
    np.testing.assert_array_equal(b[:, :a.shape[1]], a)
    assert np.any(b[:, a.shape[1]] > 0) and np.all(b[:, a.shape[1] + 1:] == 0)
    end = with_rear._s_now                                         # the flush at the end judges what waits
    assert seen and all(s_now >= c.s + vehicle.wheelbase_m or s_now == end for c, s_now in seen)
    assert sum(s_now < end for _, s_now in seen) > 5


def test_rear_axle_templates_are_aligned_where_the_rear_wheel_meets_the_feature(vehicle):
    """The same small pothole's response aligned at the front axle's arrival and at the rear axle's,
    one wheelbase later: the rear deflection's hit sits that many ticks in, and at the rear template's
    start."""
    from replay.sim.road import Feature
    from replay.sim.template_bank import responses
    pothole = Feature("small_pothole_left", 0.0, 0.3, "left", -0.035, {"edge_m": 0.02})
    ch = ("SuspDeflFL", "SuspDeflRL")
    speed, pre, post = 15.0, 5, 40
    front, = responses(vehicle, ch, speed, [pothole], pre, post)
    rear, = responses(vehicle, ch, speed, [pothole], pre, post, align_m=vehicle.wheelbase_m)
    delay = vehicle.wheelbase_m / speed / 0.01
    rate_f, rate_r = np.abs(np.diff(front[:, 1])), np.abs(np.diff(rear[:, 1]))
    assert abs(int(np.argmax(rate_f)) - (pre + delay)) <= 3
    assert abs(int(np.argmax(rate_r)) - pre) <= 3
    np.testing.assert_allclose(rear[:pre + post - int(round(delay)) - 1, 0],
                               front[int(round(delay)):pre + post - 1, 0], atol=1e-12)
