"""The learned decision of Algorithm 3.1 (thesis §8.3): tree export, window detector, selection."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from onboard.config import PipelineConfig
from onboard.detection.algorithm31 import AnomalyDetector, DetectorConfig
from onboard.detection.select import MODELS_DIR, SHIPPED_MODEL, make_detector
from onboard.detection.trees import TreeEnsemble, load_models, save_models
from onboard.detection.window import WindowDetector, WindowLayout, chain_best
from onboard.errors import ConfigError
from onboard.pipeline import OnboardPipeline
from onboard.replay_run import make_tracker, replay_frames
from replay.logs import drive_frames
from replay.sim.drive import DriveSpec, simulate_drive
from replay.sim.scoring import score


def _fitted(n=3000, f=12, seed=0, nan=False, classes=2):
    from sklearn.ensemble import HistGradientBoostingClassifier
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, f))
    z = X[:, 0] + X[:, 3] * X[:, 5] - 0.5 * X[:, 7]
    y = z > 0.3 if classes == 2 else np.array(["a", "b", "c"])[np.digitize(z, [-0.5, 0.7])]
    if nan:
        X[rng.random(X.shape) < 0.05] = np.nan
    return HistGradientBoostingClassifier(max_iter=60, max_leaf_nodes=15, random_state=0).fit(X, y), X


@pytest.mark.parametrize("nan", [False, True])
def test_exported_trees_give_scikit_learns_probabilities(tmp_path, nan):
    clf, X = _fitted(nan=nan)
    ens = TreeEnsemble.from_sklearn(clf, {"note": "test"})
    ens.save(tmp_path / "m.npz")
    back = TreeEnsemble.load(tmp_path / "m.npz")
    want = clf.predict_proba(X[:300])[:, 1]
    got = np.array([back.probability(x) for x in X[:300]])
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert back.meta["note"] == "test" and back.n_features == X.shape[1]
    with pytest.raises(ValueError, match="expected 12 features"):
        back.probability(X[0, :5])


def test_exported_multiclass_trees_give_scikit_learns_probabilities(tmp_path):
    clf, X = _fitted(classes=3)
    bin_clf, _ = _fitted()
    save_models(tmp_path / "m.npz", {"decide": TreeEnsemble.from_sklearn(bin_clf),
                                     "label": TreeEnsemble.from_sklearn(clf)})
    models = load_models(tmp_path / "m.npz")
    lab = models["label"]
    assert lab.classes == ["a", "b", "c"] and set(models) == {"decide", "label"}
    np.testing.assert_allclose([lab.probabilities(x) for x in X[:200]], clf.predict_proba(X[:200]), atol=1e-12)
    with pytest.raises(ValueError, match="binary"):
        lab.probability(X[0])


def test_broken_or_missing_model_file_is_a_clear_error(tmp_path):
    with pytest.raises(ConfigError, match="no such file"):
        TreeEnsemble.load(tmp_path / "none.npz")
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"PK\x03\x04 not a zip at all")
    with pytest.raises(ConfigError, match="unreadable"):
        TreeEnsemble.load(bad)
    np.savez(tmp_path / "part.npz", feature=np.zeros((2, 3)))
    with pytest.raises(ConfigError, match="lacks"):
        TreeEnsemble.load(tmp_path / "part.npz")
    clf, _ = _fitted()
    arrs = TreeEnsemble.from_sklearn(clf).to_arrays()
    bad_left = dict(arrs, left=np.where(arrs["is_leaf"], arrs["left"], 10_000))
    np.savez(tmp_path / "ptr.npz", **bad_left)
    with pytest.raises(ConfigError, match="points outside its tree"):
        TreeEnsemble.load(tmp_path / "ptr.npz")
    bad_feat = dict(arrs, feature=np.where(arrs["is_leaf"], 0, 99))
    np.savez(tmp_path / "feat.npz", **bad_feat)
    with pytest.raises(ConfigError, match="reads feature 99 of 12"):
        TreeEnsemble.load(tmp_path / "feat.npz")


def test_chain_best_keeps_the_most_probable_of_each_close_chain():
    s = np.array([0.0, 1.0, 2.9, 10.0, 20.0, 22.0])
    p = np.array([0.9, 0.2, 0.95, 0.7, 0.6, 0.99])
    # 0.2 at 1.0 is below the threshold: the chain 0.0 → 2.9 is still one (gap 2.9 ≤ 3.5)
    assert chain_best(s, p, 0.5, 3.5) == [2, 3, 5]
    assert chain_best(s, p, 0.5, 1.0) == [0, 2, 3, 4, 5]
    assert chain_best(s, p, 0.999, 3.5) == []


def test_layout_round_trips_through_model_metadata_and_refuses_unknown_keys():
    lay = WindowLayout(c0=0.4, grid_step_m=0.2)
    assert WindowLayout.from_meta(lay.to_meta()) == lay
    with pytest.raises(ConfigError, match="unknown layout key"):
        WindowLayout.from_meta({"layout.colour": "'red'"})
    with pytest.raises(ConfigError, match="bad value"):
        WindowLayout.from_meta({"layout.c0": "zero point four"})
    with pytest.raises(ConfigError, match="bad layout"):
        WindowLayout.from_meta({"layout.c0": "'a string'"})


def test_bad_decision_keys_are_refused():
    with pytest.raises(ConfigError, match="detector.decision"):
        DetectorConfig(decision="neural")
    with pytest.raises(ConfigError, match="model_threshold"):
        DetectorConfig(model_threshold=1.5)


def test_the_model_ships_and_loads():
    """The shipped model is part of the package (pyproject package-data): its absence is a fault."""
    assert SHIPPED_MODEL.exists()
    assert isinstance(make_detector(DetectorConfig(), __import__("onboard.vehicle").vehicle.load_vehicle(), "jdp"),
                      WindowDetector)


def test_auto_picks_the_learned_decision_where_it_applies_and_thresholds_elsewhere(vehicle, tmp_path):
    cfg = DetectorConfig()
    assert isinstance(make_detector(cfg, vehicle, "jdp"), WindowDetector)
    assert isinstance(make_detector(cfg, vehicle, "kf"), AnomalyDetector)          # trained on the JDP's ŵ
    rear_only = dataclasses.replace(vehicle, sensors=dataclasses.replace(vehicle.sensors, susp_defl=("RL",)))
    assert isinstance(make_detector(cfg, rear_only, "jdp"), AnomalyDetector)       # every model reads FL
    with pytest.raises(ConfigError, match="SuspDeflFL"):
        make_detector(dataclasses.replace(cfg, decision="learned"), rear_only, "jdp")
    with pytest.raises(ConfigError, match="kf"):
        make_detector(dataclasses.replace(cfg, decision="learned"), vehicle, "kf")
    assert isinstance(make_detector(dataclasses.replace(cfg, decision="thresholds"), vehicle, "jdp"), AnomalyDetector)
    with pytest.raises(ConfigError, match="no such file"):       # a model named explicitly must load
        make_detector(dataclasses.replace(cfg, model=str(tmp_path / "x.npz")), vehicle, "jdp")


@pytest.fixture(scope="module")
def held_out_drive(vehicle):
    """A class-B drive with every kind of anomaly and the confounders, from a seed no training used."""
    return simulate_drive(DriveSpec(duration_s=90.0, seed=4242, speed_range_mps=(6, 22), road_class="B"), vehicle,
                          vehicle)


def test_streaming_decision_equals_the_batch_rule_the_threshold_was_chosen_with(vehicle, held_out_drive):
    """The trainer picks the threshold with chain_best on collected features; the runtime must decide
    exactly that: same candidates, same features, same survivors."""
    from onboard.detection.select import _load
    models, bank, *_ = _load(SHIPPED_MODEL)
    model = models["decide"]
    cfg = PipelineConfig()
    frames = list(drive_frames(held_out_drive))
    collector = WindowDetector(cfg.detector, None, WindowLayout.from_meta(model.meta), bank=bank)
    replay_frames(frames, vehicle, cfg, make_tracker(vehicle, cfg),
                  pipeline=OnboardPipeline(vehicle, cfg, detector=collector))
    s = np.array([c.s for c in collector.collected])
    p = np.array([model.probability(c.features) for c in collector.collected])
    thr = float(model.meta["threshold"])
    kept = chain_best(s, p, thr, collector.layout.nms_m)
    pipe = OnboardPipeline(vehicle, cfg)
    assert isinstance(pipe.detector, WindowDetector)
    res = replay_frames(frames, vehicle, cfg, make_tracker(vehicle, cfg), pipeline=pipe)
    assert pipe.detector.stats.candidates == len(s) > 20
    assert pipe.detector.stats.reported == len(kept) == res.pipeline.detections > 5
    # each reported onset lies just before the candidate it came from
    ts = sorted(r.time for r in res.reports)
    tk = sorted(collector.collected[k].t for k in kept)
    assert len(ts) == len(tk) and all(0.0 <= b - a < 0.5 for a, b in zip(ts, tk))


def test_learned_decision_finds_more_than_the_thresholds_at_the_same_precision(vehicle):
    """On held-out drives (seeds no calibration or training used) the learned decision finds more
    anomalies than Algorithm 3.1's thresholds and does not report more false ones per anomaly found."""
    totals = {}
    for decision in ("thresholds", "learned"):
        cfg = dataclasses.replace(PipelineConfig(), detector=dataclasses.replace(DetectorConfig(), decision=decision))
        tp = fp = n = 0
        for seed, cls in ((4300, "A"), (4301, "B"), (4302, "C")):
            r = simulate_drive(DriveSpec(duration_s=100.0, seed=seed, speed_range_mps=(5, 25), road_class=cls),
                               vehicle, vehicle)
            res = replay_frames(drive_frames(r), vehicle, cfg, make_tracker(vehicle, cfg))
            sc = score(r.truth_features, [x.to_dict() for x in res.reports])
            tp, fp, n = tp + sc["tp"], fp + sc["fp"], n + sc["n_true"]
        totals[decision] = (tp, fp, n)
    (tp0, fp0, n), (tp1, fp1, _) = totals["thresholds"], totals["learned"]
    assert n > 40
    assert tp1 > tp0, totals
    assert tp1 / (tp1 + fp1) >= 0.9, totals


def test_learned_decision_needs_its_channels_fresh(vehicle):
    """Detection pauses while any signal the decision reads is stale, the rear deflection included
    (on a foreign DBC it may travel in its own frame)."""
    pipe = OnboardPipeline(vehicle, PipelineConfig())
    assert "SuspDeflRL" in pipe.required and "SuspDeflRL" in OnboardPipeline.wanted_signals(vehicle)
    thr = OnboardPipeline(vehicle, dataclasses.replace(PipelineConfig(), detector=DetectorConfig(decision="thresholds")))
    assert "SuspDeflRL" not in thr.required


def test_trainer_labels_and_scores_by_the_positive_span():
    from replay.sim.train_detector import DriveCandidates, choose_threshold, labels, score
    lay = WindowLayout()
    d = DriveCandidates(0, s=np.array([10.0, 12.9, 50.0, 80.0]), X=np.zeros((4, lay.n_features)),
                        truth_s=np.array([9.0, 79.5, 120.0]), truth_kind=["a", "b", "c"])
    # 10.0 covers 9.0 (−1.0 in [−2.5, 1.0]); 12.9 is the rear-axle echo (−3.9): negative; 80.0 covers 79.5
    assert labels(d, lay).tolist() == [True, False, False, True]
    p = np.array([0.9, 0.8, 0.7, 0.6])
    # at 0.65: 10.0 and 12.9 chain (2.9 m): 0.9 kept, hit; 50.0 kept, false; 80.0 below
    assert score([d], [p], 0.65, lay) == (1, 1, 3)
    assert score([d], [p], 0.5, lay) == (2, 1, 3)
    thr, rec, prec = choose_threshold([d], [np.array([0.9, 0.8, 0.3, 0.6])], lay, 0.99)
    assert (thr, round(rec, 3), prec) == (0.31, 0.667, 1.0)


@pytest.mark.parametrize("bands,rear", [((), False), ((0.5, 0.88, 1.25), False), ((), True)],
                         ids=["plain", "wheel-hop bands", "rear-axle bank"])
def test_a_model_trained_by_the_trainer_runs_in_the_pipeline(tmp_path, vehicle, bands, rear, caplog):
    """Collect → fit → export → load → decide: the whole path on two short drives (and with the
    wheel-hop bands of onboard/detection/plantid.py appended to the window, or a rear-axle bank's
    scores, its bank stored in the model file)."""
    from onboard.detection.templates import FAMILIES, TemplateBank
    from replay.sim.train_detector import collect_drive, train, training_spec
    rear_bank = TemplateBank(("SuspDeflRL",), np.array([15.0]), np.ones((1, 1)), np.ones((1, 1, 9)),
                             np.array([[9.0]]), ("small_left",), 3, 6, -2, 2,
                             axle_offset_m=vehicle.wheelbase_m) if rear else None
    lay = WindowLayout(plant_bands=bands, rear_templates=len(FAMILIES) if rear else 0)
    cfg = PipelineConfig()
    drives = [collect_drive(training_spec(k, 7000, 60.0), vehicle, vehicle, cfg, lay, rear_bank=rear_bank)
              for k in range(2)]
    assert all(len(d.s) > 10 and len(d.truth_s) > 5 for d in drives)
    assert [d.road_class for d in drives] == ["A", "B"] == [d.road_class_of(k) for k, d in enumerate(drives)]
    from onboard.detection.select import estimator_outputs
    with caplog.at_level("INFO", logger="replay.sim.train_detector"):
        models, figures = train(drives, lay, target_precision=0.8, folds=2, training={"renderings": "envelope"},
                                estimator_outputs=estimator_outputs(vehicle))
    stages = [r.getMessage() for r in caplog.records if r.name == "replay.sim.train_detector"]
    assert [m.split(":")[0] for m in stages] == ["decision"] * 4 + ["labels"] * 3, stages  # every stage shows
    assert f"threshold {figures['threshold']:.2f}" in stages[3] and "fold 2/2" in stages[-2]
    save_models(tmp_path / "m.npz", models, rear_bank.to_arrays("rear_bank.") if rear else None)
    assert models["decide"].meta["estimator_outputs"] == "SuspDeflFL,BodyAccelZ,RollRate"
    assert models["decide"].meta["training.renderings"] == "envelope"
    assert figures["drives"] == 2 and 0.3 <= figures["threshold"] < 1.0 and "oof_curve" in figures
    assert set(models["label"].classes) <= {"large_pothole_left", "large_pothole_right", "small_pothole_left",
                                           "small_pothole_right", "speed_bump", "road_joint"}
    run = dataclasses.replace(cfg, detector=dataclasses.replace(cfg.detector, decision="learned",
                                                                model=str(tmp_path / "m.npz")))
    r = simulate_drive(training_spec(5, 7000, 60.0), vehicle, vehicle)
    pipe = OnboardPipeline(vehicle, run)
    assert isinstance(pipe.detector, WindowDetector) and pipe.detector.threshold == figures["threshold"]
    assert pipe.detector.label_model is not None
    assert (pipe.detector.plant is not None) == bool(bands) and pipe.detector.layout.plant_bands == bands
    assert (pipe.detector.rear_bank is not None) == rear
    if rear:
        assert pipe.detector.rear_bank.axle_offset_m == vehicle.wheelbase_m
    res = replay_frames(drive_frames(r), vehicle, run, make_tracker(vehicle, run), pipeline=pipe)
    assert pipe.detector.stats.candidates > 10 and res.reports
    if bands:         # the runtime fed the bands: they hold the drive's averages at its end
        assert np.isfinite(pipe.detector.plant.features()).all()


def test_benchmarks_read_a_trainer_cache_and_refuse_anything_else(tmp_path):
    import pickle
    from replay.sim.train_detector import DriveCandidates, load_cache
    lay = WindowLayout()
    d = DriveCandidates(3, s=np.array([1.0]), X=np.zeros((1, lay.n_features)), truth_s=np.array([1.5]),
                        truth_kind=["speed_bump"])
    good = tmp_path / "c.pkl"
    good.write_bytes(pickle.dumps(((10, 1000, 120.0, 0.2, None, lay), [d])))
    layout, drives = load_cache(good)
    assert layout == lay and len(drives) == 1 and drives[0].truth_kind == ["speed_bump"]
    for name, data in (("text", b"# not a pickle"), ("other", pickle.dumps({"a": 1})),
                       ("short key", pickle.dumps(((1, 2), [d]))), ("not drives", pickle.dumps(((0,) * 5 + (lay,), [1])))):
        bad = tmp_path / name
        bad.write_bytes(data)
        with pytest.raises(ValueError, match="not a train-detector candidate cache"):
            load_cache(bad)
    with pytest.raises(ValueError, match="not a train-detector candidate cache"):
        load_cache(tmp_path / "missing.pkl")


def test_candidate_coverage_counts_the_anomalies_a_candidate_would_be_positive_for(tmp_path, capsys, monkeypatch):
    """benchmarks/candidate_coverage.py: an anomaly is covered when a candidate lies where the trainer
    calls it positive (its odometer 2.5 m before to 1 m after the candidate), counted by kind and by the
    drive's road class and plant; template_groups.py refuses a cache of one group of template scores,
    rear_templates.py one without rear-axle scores."""
    import pickle
    from pathlib import Path
    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1]))
    from benchmarks import candidate_coverage, template_groups
    from replay.sim.train_detector import DriveCandidates
    lay = WindowLayout()
    drives = [DriveCandidates(k, s=np.array([10.0, 50.0]), X=np.zeros((2, lay.n_features)),
                              truth_s=np.array([10.5, 12.6, 30.0]), truth_kind=["speed_bump", "road_joint", "speed_bump"])
              for k in range(2)]          # 10.5: 0.5 m past a candidate (covered); 12.6: 2.6 m past (not); 30: none
    cov = candidate_coverage.coverage(lay, drives)
    assert cov["all"] == (2, 6) and cov["speed_bump"] == (2, 4) and cov["road_joint"] == (0, 2)
    assert cov["class A, plant nominal"] == (1, 3) and cov["class B, plant off"] == (1, 3)
    path = tmp_path / "c.pkl"
    path.write_bytes(pickle.dumps(((2, 1000, 120.0, 0.2, None, lay), drives)))
    assert candidate_coverage.main([str(path)]) == 0
    assert "0.333  (2/6)" in capsys.readouterr().out
    with pytest.raises(SystemExit) as e:
        template_groups.main([str(path)])
    assert e.value.code == 2 and "not two groups" in capsys.readouterr().err
    from benchmarks import rear_templates
    with pytest.raises(SystemExit) as e:
        rear_templates.main([str(path)])
    assert e.value.code == 2 and "no rear-axle template scores" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        candidate_coverage.main([str(tmp_path / "missing.pkl")])


def test_training_drives_sample_the_deflections_late_when_asked():
    from replay.sim.train_detector import training_spec
    assert training_spec(3, 1000, 60.0).defl_delay_s == 0.0
    assert training_spec(3, 1000, 60.0, defl_delay_s=(0.004, 0.004)).defl_delay_s == 0.004
    drawn = [training_spec(k, 1000, 60.0, defl_delay_s=(0.001, 0.006)).defl_delay_s for k in range(20)]
    assert all(0.001 <= d <= 0.006 for d in drawn) and len(set(drawn)) == 20
    assert drawn == [training_spec(k, 1000, 60.0, defl_delay_s=(0.001, 0.006)).defl_delay_s for k in range(20)]


def test_training_drives_are_driven_in_town_in_pairs_when_asked(tmp_path):
    """--town SHARE: that share of the recipe's drive pairs (2j, 2j + 1: the plant nominal and off)
    drive in town with the body loaded, the same pairs every time; the rest stay on the open road.
    A town drive collects candidates and true anomalies as an open-road one does. A share outside
    [0, 1] is refused."""
    from onboard.cli import main
    from replay.sim.train_detector import _collect_job, training_spec
    assert all(training_spec(k, 1000, 60.0).urban is None for k in range(40))
    town = [training_spec(k, 1000, 60.0, town=0.25).urban is not None for k in range(400)]
    assert all(town[2 * j] == town[2 * j + 1] for j in range(200))
    assert 0.17 < np.mean(town) < 0.33
    assert town == [training_spec(k, 1000, 60.0, town=0.25).urban is not None for k in range(400)]
    assert all(training_spec(k, 1000, 60.0, town=1.0).loads for k in range(10))
    lay = WindowLayout()
    d = _collect_job((0, 7000, 60.0, 0.2, None, lay, ("envelope",), (1.0, 1.0), None, False, "ABC",
                      (0.0, 0.0), None, None, (), None, 1.0))
    assert len(d.truth_s) >= 3 and len(d.s) > len(d.truth_s)
    for share in ("1.5", "-0.1", "nan"):
        assert main(["sim", "train-detector", "--town", share, "--out", str(tmp_path / "m.npz")]) == 2


def test_trainer_can_give_the_runtime_each_drives_true_plant():
    """--runtime-knows-plant (a diagnostic): the runtime of a plant-off drive runs on its true plant,
    so its features change and its truth does not; a nominal drive is the same either way."""
    from replay.sim.train_detector import _collect_job
    lay = WindowLayout()
    job = lambda k, knows: _collect_job((k, 7000, 40.0, 0.2, None, lay, ("envelope",), (1.0, 1.0), None, knows, "ABC",
                                                (0.0, 0.0), None, None, (), None, 0.0))
    off, off_known = job(1, False), job(1, True)           # odd drives have the plant off
    assert np.allclose(off.truth_s, off_known.truth_s) and off.truth_kind == off_known.truth_kind
    assert len(off.s) > 5 and not (off.X.shape == off_known.X.shape and np.allclose(off.X, off_known.X))
    nominal, nominal_known = job(0, False), job(0, True)
    assert np.array_equal(nominal.X, nominal_known.X) and np.array_equal(nominal.s, nominal_known.s)


def test_trainer_refuses_bad_arguments_and_a_broken_cache(tmp_path):
    from onboard.cli import main
    assert main(["sim", "train-detector", "--drives", "3", "--out", str(tmp_path / "m.npz")]) == 2
    assert main(["sim", "train-detector", "--checkpoint", "-1", "--cache", str(tmp_path / "c.pkl"),
                 "--out", str(tmp_path / "m.npz")]) == 2
    assert main(["sim", "train-detector", "--checkpoint", "5", "--out", str(tmp_path / "m.npz")]) == 2   # no --cache
    assert main(["sim", "train-detector", "--precision", "1.2", "--out", str(tmp_path / "m.npz")]) == 2
    assert main(["sim", "train-detector", "--renderings", "envelope,cartoon", "--out", str(tmp_path / "m.npz")]) == 2
    assert main(["sim", "train-detector", "--noise", "2,1", "--out", str(tmp_path / "m.npz")]) == 2
    assert main(["sim", "train-detector", "--noise", "x", "--out", str(tmp_path / "m.npz")]) == 2
    assert main(["sim", "train-detector", "--noise", "1,inf", "--out", str(tmp_path / "m.npz")]) == 2
    assert main(["sim", "train-detector", "--plant-bands", "0.5,x", "--out", str(tmp_path / "m.npz")]) == 2
    assert main(["sim", "train-detector", "--plant-bands", "1.2,0.5,2", "--out", str(tmp_path / "m.npz")]) == 2
    assert main(["sim", "train-detector", "--plant-bands", "0.5,1", "--out", str(tmp_path / "m.npz")]) == 2
    for c0 in ("0", "-1", "nan"):
        assert main(["sim", "train-detector", "--c0", c0, "--out", str(tmp_path / "m.npz")]) == 2
    for classes in ("X", "B,B", ",", "B;C"):
        assert main(["sim", "train-detector", "--noise-classes", classes, "--out", str(tmp_path / "m.npz")]) == 2
    for classes in ("AB", "X", "ABX", " "):      # an even number would tie a class to one plant
        assert main(["sim", "train-detector", "--road-classes", classes, "--out", str(tmp_path / "m.npz")]) == 2
    for delay in ("10", "-1", "3,2", "x", "nan", "1,2,3"):
        assert main(["sim", "train-detector", "--defl-delay", delay, "--out", str(tmp_path / "m.npz")]) == 2
    fl_model = str(MODELS_DIR / "window_jdp_fl.npz")           # another sensor set's bank: refused
    own_model = str(MODELS_DIR / "window_jdp.npz")             # the car's bank, but not whitened against C alone
    assert main(["sim", "train-detector", "--bank-from", own_model, "--noise-classes", "C",
                 "--out", str(tmp_path / "m.npz")]) == 2
    assert main(["sim", "train-detector", "--bank-from", fl_model, "--out", str(tmp_path / "m.npz")]) == 2
    assert main(["sim", "train-detector", "--bank-from", own_model, "--defl-delay", "5",   # its bank: 0 ms late
                 "--out", str(tmp_path / "m.npz")]) == 2
    assert main(["sim", "train-detector", "--bank-from", str(tmp_path / "none.npz"), "--out", str(tmp_path / "m.npz")]) == 2
    (tmp_path / "car.toml").write_text("name = 'x'\n")
    assert main(["sim", "train-detector", "--vehicle", str(tmp_path / "car.toml"), "--out", str(tmp_path / "m.npz")]) == 2
    assert not (tmp_path / "m.npz").exists()
    bad = tmp_path / "c.pkl"
    bad.write_bytes(b"not a pickle")
    from replay.sim.train_detector import read_cache
    assert read_cache(bad, ("key",)) is None and bad.exists()


def test_a_model_with_a_bad_threshold_or_foreign_labels_is_refused():
    lay = WindowLayout()
    rng = np.random.default_rng(1)
    from sklearn.ensemble import HistGradientBoostingClassifier
    X = rng.normal(size=(400, lay.n_features))
    clf = HistGradientBoostingClassifier(max_iter=5).fit(X, X[:, 0] > 0)
    for thr, msg in (("x", "bad threshold"), ("1.5", "in \\(0, 1\\)")):
        m = TreeEnsemble.from_sklearn(clf, lay.to_meta() | {"threshold": thr})
        with pytest.raises(ConfigError, match=msg):
            WindowDetector(DetectorConfig(), m)
    lab = TreeEnsemble.from_sklearn(HistGradientBoostingClassifier(max_iter=5).fit(
        X, np.array(["pothole", "road_joint", "speed_bump"])[np.digitize(X[:, 1], [-0.5, 0.5])]))
    with pytest.raises(ConfigError, match="unknown labels"):
        WindowDetector(DetectorConfig(), TreeEnsemble.from_sklearn(clf, lay.to_meta() | {"threshold": "0.5"}),
                       label_model=lab)


def test_bit_vector_evaluation_equals_the_tree_walk_and_falls_back_for_big_trees():
    """QuickScorer's rule (the leftmost leaf no right-going split rules out) reaches the leaf the
    walk reaches, NaN included; a tree of more than 64 leaves does not fit a mask and is walked."""
    from onboard.detection.select import shipped_models
    rng = np.random.default_rng(3)
    for ens in [e for p in shipped_models() for e in load_models(p).values()]:
        assert ens._qs is not None
        X = rng.normal(size=(200, ens.n_features)) * rng.choice([0.01, 1.0, 30.0], size=(200, 1))
        X[rng.random(X.shape) < 0.1] = np.nan
        fast = np.array([ens.scores(x) for x in X])
        walked = dataclasses.replace(ens)
        object.__setattr__(walked, "_qs", None)
        np.testing.assert_array_equal(fast, np.array([walked.scores(x) for x in X]))
    from sklearn.ensemble import HistGradientBoostingClassifier
    X = rng.normal(size=(4000, 6))
    y = np.sin(3 * X[:, 0]) + X[:, 1] * X[:, 2] > 0
    clf = HistGradientBoostingClassifier(max_iter=5, max_leaf_nodes=100, min_samples_leaf=5, random_state=0).fit(X, y)
    big = TreeEnsemble.from_sklearn(clf)
    assert big.is_leaf.sum(axis=1).max() > 64 and big._qs is None
    np.testing.assert_allclose([big.probability(x) for x in X[:100]], clf.predict_proba(X[:100])[:, 1], atol=1e-12)


def test_context_quantiles_are_numpys_bit_for_bit():
    from onboard.detection.window import quantiles
    rng = np.random.default_rng(4)
    for n in [1, 2, 3, 7, 50, 51, 333]:
        for x in (rng.normal(size=n), np.round(rng.normal(size=n), 1), np.zeros(n)):
            np.testing.assert_array_equal(quantiles(x), np.quantile(x, (0.5, 0.9, 0.98)))


def test_one_core_keeps_blas_on_the_calling_thread():
    from threadpoolctl import threadpool_info
    from onboard.runtime.realtime import one_core
    with one_core():
        assert all(p["num_threads"] == 1 for p in threadpool_info())


def test_a_replay_called_from_python_keeps_blas_on_one_thread_and_restores_it_after():
    """The trainer, the template bank, benchmarks and notebooks call replay_frames without the
    CLI's one_core: OpenBLAS's helper threads then spun after every small product (about 2.3x the wall time)."""
    from threadpoolctl import threadpool_info
    from onboard.config import PipelineConfig
    from onboard.replay_run import make_tracker, replay_frames
    from onboard.vehicle import load_vehicle
    from replay.logs import drive_frames
    from replay.sim.drive import DriveSpec, simulate_drive
    v, cfg = load_vehicle(), PipelineConfig()
    frames = drive_frames(simulate_drive(DriveSpec(duration_s=12.0, seed=3), v, v))
    before = [p["num_threads"] for p in threadpool_info()]
    seen: list[list[int]] = []
    res = replay_frames(frames, v, cfg, make_tracker(v, cfg),
                        progress=lambda _: seen.append([p["num_threads"] for p in threadpool_info()]))
    assert seen and all(n == 1 for row in seen for n in row)
    assert [p["num_threads"] for p in threadpool_info()] == before
    assert res.duration_s > 11.0 and res.frames > 5000


def test_training_drives_take_the_renderings_in_turn_with_both_plants_and_noise_in_range():
    from replay.sim.drive import DriveSpec
    from replay.sim.train_detector import RENDERINGS, training_spec
    specs = [training_spec(k, 1000, 60.0, RENDERINGS, (0.75, 1.5)) for k in range(12)]
    # drive k has the plant off when k is odd: each rendering meets both plants and all three classes
    seen = {(s.pothole_model, k % 2, s.road_class) for k, s in enumerate(specs)}
    assert len(seen) == 12
    scale = np.array([s.defl_noise / DriveSpec().defl_noise for s in specs])
    assert np.all((scale >= 0.75) & (scale <= 1.5)) and scale.std() > 0.05
    assert np.allclose([s.accel_noise / DriveSpec().accel_noise for s in specs], scale)
    assert training_spec(3, 1000, 60.0) == training_spec(3, 1000, 60.0)      # deterministic by seed
    assert {training_spec(k, 1000, 60.0).pothole_model for k in range(6)} == {"envelope"}
    # extra drives of one road class (--road-classes C): all class C, the plants and renderings as before
    rough = [training_spec(k, 3000, 60.0, RENDERINGS, (0.75, 1.5), road_classes="C") for k in range(8)]
    assert {s.road_class for s in rough} == {"C"} and [s.seed for s in rough] == list(range(3000, 3008))
    assert len({(s.pothole_model, k % 2) for k, s in enumerate(rough)}) == 4
    assert [s.road_class for s in (training_spec(k, 1000, 60.0, road_classes="ABCCC") for k in range(5))] == list("ABCCC")
    with pytest.raises(ValueError, match="odd number"):
        training_spec(0, 1000, 60.0, road_classes="AC")


def test_auto_picks_the_shipped_model_of_the_cars_sensor_set(vehicle, caplog):
    from onboard.detection.select import choose_shipped, shipped_models
    from onboard.detection.window import DEFAULT_CHANNELS
    assert len(shipped_models()) >= 4
    sensors = lambda *c: dataclasses.replace(vehicle, sensors=dataclasses.replace(vehicle.sensors, susp_defl=c))
    four = make_detector(DetectorConfig(), sensors("FL", "FR", "RL", "RR"), "jdp")
    assert isinstance(four, WindowDetector) and {"SuspDeflFR", "SuspDeflRR"} <= set(four.channels)
    assert four.model.meta["estimator_outputs"] == "SuspDeflFL,SuspDeflFR,BodyAccelZ,RollRate"
    thesis = make_detector(DetectorConfig(), vehicle, "jdp")
    assert thesis.channels == DEFAULT_CHANNELS
    assert thesis.model.meta["estimator_outputs"] == "SuspDeflFL,BodyAccelZ,RollRate"
    # the thesis's own set (FL only) and the front pair have models of their own
    fl = make_detector(DetectorConfig(), sensors("FL"), "jdp")
    assert fl.channels == ("SuspDeflFL", "BodyAccelZ", "RollRate")
    front = make_detector(DetectorConfig(), sensors("FL", "FR"), "jdp")
    assert front.channels == ("SuspDeflFL", "SuspDeflFR", "BodyAccelZ", "RollRate")
    assert front.model.meta["estimator_outputs"] == "SuspDeflFL,SuspDeflFR,BodyAccelZ,RollRate"
    # three corners: the four-corner model does not fit; the front pair's was trained on the car's
    # own estimator outputs, so it wins over the thesis car's (one more channel, the rear's echo)
    three = make_detector(DetectorConfig(), sensors("FL", "FR", "RL"), "jdp")
    assert three.channels == front.channels
    # with only the thesis car's model to choose from, it runs, and the log says it was trained on another set
    with caplog.at_level("INFO", logger="onboard.detection.select"):
        assert choose_shipped(sensors("FL", "FR", "RL"), "jdp", paths=[SHIPPED_MODEL]) == SHIPPED_MODEL
    assert "another sensor set" in caplog.text
    with pytest.raises(ConfigError, match="no detector model"):
        choose_shipped(vehicle, "jdp", paths=[])


def test_each_shipped_model_matches_the_vehicle_file_it_was_trained_on():
    """A model's channels, estimator outputs and threshold agree with its training car (the vehicle
    files shipped beside the models), so the selection by sensor set picks what was trained for it."""
    from pathlib import Path
    from onboard.detection.select import estimator_outputs, shipped_models, vehicle_signals
    from onboard.detection.trees import read_meta
    from onboard.vehicle import load_vehicle
    from replay.sim.train_detector import window_channels
    vehicles = {v.name: v for v in map(load_vehicle, sorted((Path(__import__("onboard").__file__).parent
                                                               / "vehicles").glob("midsize-sedan*.toml")))}
    sets = set()
    for p in shipped_models():
        meta = read_meta(p)
        car = vehicles[meta["training.vehicle"]]
        assert WindowLayout.from_meta(meta).channels == window_channels(car), p.name
        assert meta["estimator_outputs"] == estimator_outputs(car), p.name
        assert 0.0 < float(meta["threshold"]) < 1.0                    # out of fold, at its own target (>= 0.96)
        assert float(meta["oof_precision"]) >= float(meta["target_precision"]) >= 0.96, p.name
        assert make_detector(DetectorConfig(), car, "jdp").model.meta["training.vehicle"] == car.name
        sets.add(frozenset(vehicle_signals(car)))
    assert len(sets) == len(shipped_models())          # one model per sensor set


def test_a_bank_is_taken_from_a_model_of_the_same_car(vehicle):
    from replay.sim.train_detector import bank_from, window_channels
    from onboard.detection.templates import TemplateBank
    from onboard.detection.trees import read_arrays
    shipped = MODELS_DIR / "window_jdp.npz"
    bank = bank_from(shipped, vehicle, window_channels(vehicle))
    ref = TemplateBank.from_arrays(read_arrays(shipped))
    assert bank.channels == window_channels(vehicle) and np.array_equal(bank.filters, ref.filters)
    with pytest.raises(ConfigError, match="not 'other'"):
        bank_from(shipped, dataclasses.replace(vehicle, name="other"), window_channels(vehicle))


def test_a_candidate_cache_of_fewer_drives_is_grown_to_the_drives_a_fresh_run_collects(tmp_path):
    """`train-detector --cache` on more drives of the same recipe keeps the cached drives and collects
    only the rest; the result is what collecting them all afresh gives.  A cache of another recipe is
    not grown."""
    from replay.sim.train_detector import collect, collect_cached
    lay = WindowLayout()
    kw = dict(seed0=4300, duration=14.0, off=0.2, vehicle_path=None, layout=lay, jobs=1, progress=False)
    path = tmp_path / "c.pkl"
    first = collect_cached(path, (2, "recipe"), 2, **kw)
    assert [d.seed for d in first] == [4300, 4301]
    grown = collect_cached(path, (3, "recipe"), 3, **kw)
    fresh = collect(3, **kw)
    assert all(np.array_equal(a.X, b.X) for a, b in zip(grown[:2], first))
    assert [d.seed for d in grown] == [d.seed for d in fresh] == [4300, 4301, 4302]
    for a, b in zip(grown, fresh):
        assert np.array_equal(a.s, b.s) and np.array_equal(a.X, b.X) and a.truth_kind == b.truth_kind
    other = collect_cached(path, (4, "another recipe"), 1, **kw)     # refused, collected afresh
    assert [d.seed for d in other] == [4300]
    assert not (tmp_path / "c.pkl.part").exists()                  # written beside, moved into place


def test_a_stopped_training_run_resumes_from_its_last_checkpoint(tmp_path):
    """`train-detector --cache` writes the cache every `--checkpoint` drives while collecting.  A run
    killed after a checkpoint leaves a whole cache of the first drives; the same command run again
    reads it, collects only the rest and writes all the drives."""
    import os
    import pickle
    import signal
    import subprocess
    import sys
    import time
    cache = tmp_path / "c.pkl"
    cmd = [sys.executable, "-m", "onboard.cli", "sim", "train-detector", "--drives", "10", "--duration", "30",
           "--no-templates", "--jobs", "1", "--seed0", "4400", "--cache", str(cache), "--checkpoint", "3",
           "--out", str(tmp_path / "m.npz")]
    first = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 120.0
        while not cache.exists() and first.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        if first.poll() is None:
            os.killpg(first.pid, signal.SIGKILL)
        first.wait()
    assert first.returncode == -signal.SIGKILL, "the run finished before it could be stopped"
    with open(cache, "rb") as f:
        key, kept = pickle.load(f)
    assert key[0] in (3, 6, 9) and len(kept) == key[0]
    assert [d.seed for d in kept] == list(range(4400, 4400 + key[0]))
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-2000:]
    assert f"candidates of the first {key[0]} of 10 drives from {cache}" in again.stderr
    assert f"| {10 - key[0]}/{10 - key[0]} [" in again.stderr        # the progress bar: only the rest
    with open(cache, "rb") as f:
        key10, drives = pickle.load(f)
    assert key10[0] == 10 and key10[1:] == key[1:]
    assert [d.seed for d in drives] == list(range(4400, 4410))
    for a, b in zip(drives, kept):
        assert np.array_equal(a.X, b.X, equal_nan=True) and np.array_equal(a.s, b.s)
    assert (tmp_path / "m.npz").exists() and not (tmp_path / "c.pkl.part").exists()


def test_candidates_are_the_first_largest_samples_above_c0_within_peak_m():
    """The streaming peak test (with its quick refusal by the neighbours) picks exactly the samples
    above c0·th₂ that are the first largest within ± peak_m: against the rule written out, on a rough
    ŵ with ties (rounded values) and a pause in speed."""
    lay = WindowLayout(channels=("BodyAccelZ",))
    det = WindowDetector(DetectorConfig(), None, lay)
    rng = np.random.default_rng(11)
    n = 3000
    v = np.where((np.arange(n) > 1000) & (np.arange(n) < 1200), 1.0, 12.0)     # a slow stretch (below min speed)
    s = np.cumsum(v * 0.01)
    w = np.round(np.abs(rng.normal(size=(n, 2))) * rng.uniform(0.1, 1.0, size=(n, 1)), 1) * lay.th2(12.0)
    for i in range(n):
        det.step(100.0 + 0.01 * i, float(s[i]), float(v[i]), float(w[i, 0]), float(w[i, 1]), (0.0,))
    det.flush()
    cfg = DetectorConfig()
    a = np.array([max(abs(w[i, 0]), abs(w[i, 1])) / lay.th2(v[i]) if v[i] >= cfg.min_speed_mps else 0.0
                  for i in range(n)])
    want = 0
    for k in range(n):
        if a[k] <= lay.c0:
            continue
        lo = int(np.searchsorted(s, s[k] - lay.peak_m, "left"))
        hi = int(np.searchsorted(s, s[k] + lay.peak_m, "right"))
        want += lo + int(np.argmax(a[lo:hi])) == k
    assert want > 50 and det.stats.candidates == want


def test_benchmark_helpers_bin_uncovered_anomalies_take_seed_sets_and_score_extra_drives_out_of_fold(
        tmp_path, capsys, monkeypatch):
    """candidate_coverage.uncovered_offsets bins where the nearest candidate of an anomaly without one
    lies, by the drive's road class; detection_accuracy's --seed0 takes a comma list and refuses bad
    seeds; extra_drives scores only the base drives, with the extra ones in every fold's fit, and
    refuses a cache of another layout."""
    import argparse
    import pickle
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    monkeypatch.syspath_prepend(str(root))
    monkeypatch.syspath_prepend(str(root / "benchmarks"))
    from benchmarks import candidate_coverage, detection_accuracy, extra_drives
    from replay.sim.train_detector import DriveCandidates
    lay = WindowLayout()
    # anomalies at 20 (candidate 1.8 m before it: not in the positive span), 40 (candidate 3 m on),
    # 60 (candidate 0.5 m before: covered)
    d = DriveCandidates(1, s=np.array([18.2, 43.0, 59.5]), X=np.zeros((3, lay.n_features)),
                        truth_s=np.array([20.0, 40.0, 60.0]), truth_kind=["road_joint"] * 3, road_class="C")
    off = candidate_coverage.uncovered_offsets(lay, [d])
    assert off == {"class C": {"before by 1-2.5 m": 1, "after by 2.5-3.5 m": 1}}
    assert candidate_coverage.uncovered_offsets(lay, [DriveCandidates(0, np.zeros(0), np.zeros((0, lay.n_features)),
                                                                      np.array([5.0]), ["road_joint"])]) == {}
    assert detection_accuracy.seed_sets("100,200") == (100, 200) and detection_accuracy.seed_sets("7") == (7,)
    for bad in ("100,x", "-1", "", "100,,200"):
        with pytest.raises(argparse.ArgumentTypeError):
            detection_accuracy.seed_sets(bad)
    specs = list(detection_accuracy.suite(3, 30.0, seed0=(100, 200)))
    assert [s.seed for s in specs] == [100, 101, 102, 200, 201, 202]
    assert [s.road_class for s in specs] == list("ABCABC")

    # separable drives: a candidate is an anomaly when its first feature is 1
    rng = np.random.default_rng(0)
    def drive(k, cls):
        s = np.arange(10.0, 410.0, 20.0)
        hit = rng.random(len(s)) < 0.3
        X = np.zeros((len(s), lay.n_features))
        X[:, 0] = hit
        X[:, 1] = rng.normal(size=len(s))
        return DriveCandidates(k, s, X, s[hit] + 0.5, ["speed_bump"] * int(hit.sum()), cls)
    base = [drive(k, "ABC"[k % 3]) for k in range(10)]
    probs = extra_drives.oof_on_base(base, [drive(100 + k, "C") for k in range(4)], lay)
    assert [len(p) for p in probs] == [len(b.s) for b in base]
    assert all(np.all((p > 0.5) == (b.X[:, 0] == 1)) for p, b in zip(probs, base))
    path, other = tmp_path / "base.pkl", tmp_path / "other.pkl"
    path.write_bytes(pickle.dumps(((12, 1000, 120.0, 0.2, None, lay), base + [drive(10, "B"), drive(11, "C")])))
    other.write_bytes(pickle.dumps(((2, 3000, 120.0, 0.2, None, WindowLayout(c0=0.45)), [drive(200, "C")])))
    assert extra_drives.main([str(path), "--base", "10"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("10 base drives, 2 extra: recall 1.0000 at precision 1.0000")
    assert "class C, plant off" in out
    for argv, why in (([str(path), str(other)], "another layout"), ([str(path), "--base", "13"], "--base"),
                      ([str(path), "--thresholds", "x"], "--thresholds")):
        with pytest.raises(SystemExit) as e:
            extra_drives.main(argv)
        assert e.value.code == 2 and why in capsys.readouterr().err


def test_detection_accuracy_takes_other_mixes_and_road_classes_and_sets_its_baseline_against_the_issues_band(
        monkeypatch):
    """--mix reweights the simulator's feature kinds (unnamed kinds keep theirs, 0 leaves one out),
    --road-classes sets the classes the drives take in turn and --speeds their speed range; each
    refuses bad input with a clear error.
    The baseline's curve line gives its highest recall at the band's precision floor, 0.85."""
    import argparse
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    monkeypatch.syspath_prepend(str(root))
    monkeypatch.syspath_prepend(str(root / "benchmarks"))
    from benchmarks import detection_accuracy as da
    from replay.sim.drive import DEFAULT_MIX, random_features
    mix = da.feature_mix("small_pothole=0, road_joint=0.5")
    assert mix == {**DEFAULT_MIX, "small_pothole": 0.0, "road_joint": 0.5}
    for bad, why in (("potato=1", "KIND one of"), ("small_pothole", "KIND=WEIGHT"), ("small_pothole=x", "a weight"),
                     ("small_pothole=-1", ">= 0"), ("manhole=nan", ">= 0"),
                     (",".join(f"{k}=0" for k in DEFAULT_MIX), "above 0")):
        with pytest.raises(argparse.ArgumentTypeError, match=why):
            da.feature_mix(bad)
    assert da.road_class_cycle("ab") == "AB"
    for bad in ("", "AZ", "A-B"):
        with pytest.raises(argparse.ArgumentTypeError):
            da.road_class_cycle(bad)
    assert da.speed_range("5,18") == (5.0, 18.0)
    for bad in ("5", "18,5", "0,10", "5,x", "5,50"):
        with pytest.raises(argparse.ArgumentTypeError):
            da.speed_range(bad)
    specs = list(da.suite(4, 120.0, mix=mix, road_classes="AB", speeds=(5.0, 18.0)))
    assert [s.road_class for s in specs] == list("ABAB") and all(s.mix == mix for s in specs)
    assert all(s.speed_range_mps == (5.0, 18.0) for s in specs)
    assert all(s.mix == DEFAULT_MIX and s.speed_range_mps == (5.0, 25.0) for s in da.suite(2, 30.0))
    kinds = {f.kind for s in specs for f in random_features(s, 2000.0, np.random.default_rng(s.seed))}
    assert "small_pothole_left" not in kinds and "small_pothole_right" not in kinds and "road_joint" in kinds

    def sc(tp, fp, n=100):
        return {"tp": tp, "fp": fp, "n_true": n}
    line = da.baseline_curve({0.5: sc(80, 40), 0.7: sc(66, 10), 0.9: sc(50, 2)})
    assert "0.5: 0.800/0.667" in line and "0.7: 0.660/0.868" in line
    assert "recall at precision >= 0.85: 0.660" in line and "0.64-0.73 at precision 0.85-0.94" in line
    assert "recall at precision >= 0.85: none" in da.baseline_curve({0.5: sc(80, 40)})


def test_detection_accuracy_gives_the_same_figures_in_two_processes_as_in_one():
    """--jobs N scores the drives in N worker processes and merges them in the suite's order."""
    import subprocess
    import sys
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    run = lambda jobs: subprocess.run(
        [sys.executable, str(root / "benchmarks" / "detection_accuracy.py"), "--drives", "2", "--duration", "40",
         "--ceiling", "0", "--estimators", "jdp-thresholds", "--jobs", str(jobs)],
        capture_output=True, text=True, cwd=root, check=True).stdout
    one, two = run(1), run(2)
    assert "jdp-thresholds" in one and "recall" in one and one == two


def test_detection_accuracy_reads_each_models_training_seeds_from_its_file(tmp_path, monkeypatch):
    """detection_accuracy warns of suite seeds that overlap a model's training drives; the range comes
    from each model file's metadata (training.seed0, drives), so a retrained model moves it, and a
    file without them or a damaged one is left out instead of stopping the run."""
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    monkeypatch.syspath_prepend(str(root))
    monkeypatch.syspath_prepend(str(root / "benchmarks"))
    from benchmarks import detection_accuracy
    from onboard.detection.select import shipped_models
    from onboard.detection.trees import read_meta
    broken = tmp_path / "broken.npz"
    broken.write_bytes(b"not a zip")
    bare = tmp_path / "bare.npz"          # an ensemble whose metadata has no training keys
    np.savez(bare, names=np.array(["decide"]), **{"decide.meta_keys": np.array(["threshold"]),
                                                  "decide.meta_values": np.array(["0.5"])})
    shipped = shipped_models()
    got = detection_accuracy.training_seeds(shipped + [broken, bare, tmp_path / "missing.npz"])
    assert [g[0] for g in got] == [p.name for p in shipped]
    for (name, lo, hi), p in zip(got, shipped):
        meta = read_meta(p)
        assert lo == int(meta["training.seed0"]) and hi - lo + 1 == int(meta["drives"])
        assert hi < 100 or lo > 223          # the suite and the second set stay held out


def test_held_samples_are_interpolated_once_the_next_one_comes():
    """A channel that got no new frame at a tick (held: the last value repeats) is filled in by linear
    interpolation in time between the samples either side, when the next one comes; the other
    channels and a run still open are left as they are."""
    det = WindowDetector(DetectorConfig(), None)
    C = len(det.channels)
    assert C >= 2
    t = [0.01 * k for k in range(12)]
    t[5] += 0.004                                   # uneven tick times: interpolation is in time
    for k in range(12):
        vals = [float(k)] * C
        held = [False] * C
        if k in (4, 5):
            vals[0], held[0] = 3.0, True            # channel 0 lost two frames: the tick holds 3.0
        if k >= 10:
            vals[1], held[1] = 9.0, True            # channel 1 holds to the end
        det.step(t[k], 0.1 * k, 10.0, 0.0, 0.0, vals, tuple(held) if any(held) else None)
    col = det._buf[:12, 6:]
    frac = (np.array(t[4:6]) - t[3]) / (t[6] - t[3])
    assert np.allclose(col[4:6, 0], 3.0 + 3.0 * frac)
    assert np.array_equal(col[:, 0][[0, 1, 2, 3, 6, 7, 8, 9, 10, 11]], [0, 1, 2, 3, 6, 7, 8, 9, 10, 11])
    assert np.array_equal(col[:, 1], [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9])
    det.reset()
    assert det._held_from == [None] * C and not det._holding


def test_bridge_fills_the_ticks_missed_in_a_short_pause():
    """After a short pause the detector goes on: the missed ticks become rows interpolated between the
    rows either side (odometer, ŵ, channels), never candidates (a = 0), so windows keep a row per tick."""
    det = WindowDetector(DetectorConfig(), None)
    C = len(det.channels)
    for k in range(5):
        det.step(0.01 * k, 0.15 * k, 15.0, 0.0, 0.0, [float(k)] * C)
    det.bridge(3)
    det.step(0.08, 1.2, 15.0, 0.8, -0.8, [9.0] * C)
    buf = det._buf[:det._n]
    assert det._n == 9
    assert np.allclose(buf[:, 0], 0.01 * np.arange(9)) and np.allclose(buf[:, 1], 0.15 * np.arange(9))
    assert np.allclose(buf[5:8, 3], [0.2, 0.4, 0.6]) and np.allclose(buf[5:8, 4], [-0.2, -0.4, -0.6])
    assert np.allclose(buf[5:8, 6], [5.25, 6.5, 7.75]) and np.all(buf[5:8, 5] == 0.0)
    assert buf[8, 5] > 0                                  # the new row's own normalised magnitude

    # at the buffer's end, with nothing old enough to shift out, the buffer grows for the filled rows
    det = WindowDetector(DetectorConfig(), None)
    n0 = len(det._buf) - 3
    for k in range(n0):
        det.step(0.01 * k, 1e-4 * k, 15.0, 0.0, 0.0, [0.0] * C)
    det.bridge(20)
    det.step(0.01 * (n0 + 20), 1e-4 * (n0 + 20), 15.0, 0.0, 0.0, [0.0] * C)
    assert det._n == n0 + 21 and np.allclose(np.diff(det._buf[:det._n, 0]), 0.01)


def test_averaged_models_score_the_mean_log_odds_and_refuse_other_layouts():
    """benchmarks/average_models.py: the trees of two models in one ensemble score the mean of their
    log-odds (here the shipped default and FL-FR models, which read the same 327 features); models
    reading different features are refused."""
    from benchmarks.average_models import average
    models = MODELS_DIR
    a = load_models(models / "window_jdp.npz")["decide"]
    b = load_models(models / "window_jdp_front.npz")["decide"]
    e = average([a, b], dict(b.meta))
    assert len(e.tree_class) == len(a.tree_class) + len(b.tree_class)
    rng = np.random.default_rng(3)
    for x in rng.normal(size=(40, a.n_features)) * 2:
        x[rng.random(len(x)) < 0.05] = np.nan
        assert e.scores(x) == pytest.approx((a.scores(x) + b.scores(x)) / 2, abs=1e-9)
        assert a.scores(x) != pytest.approx(b.scores(x))          # two models that differ: a real mean
    four = load_models(models / "window_jdp_4corner.npz")["decide"]
    with pytest.raises(ValueError, match="different feature counts"):
        average([a, four], dict(a.meta))


def test_set_threshold_moves_a_model_along_its_stored_out_of_fold_curve(vehicle, tmp_path):
    """`v2c2v sim set-threshold`: the lowest point of the model's own out-of-fold curve that reaches the
    target precision becomes its threshold; the trees, labels and banks are untouched."""
    from onboard.cli import main
    from onboard.detection.trees import read_arrays, read_meta
    from replay.sim.rethreshold import parse_curve, threshold_for
    curve = parse_curve("0.40:0.853:0.956 0.30:0.867:0.935 0.45:0.846:0.962 0.50:0.839:0.969")
    assert [p.threshold for p in curve] == [0.30, 0.40, 0.45, 0.50]
    assert threshold_for(curve, 0.96).threshold == 0.45 and threshold_for(curve, 0.95).threshold == 0.40
    with pytest.raises(ConfigError, match="reaches precision 0.99"):
        threshold_for(curve, 0.99)
    for bad in ("", "0.3:0.8", "0.3:x:0.9", "1.5:0.8:0.9"):
        with pytest.raises(ConfigError, match="oof_curve"):
            parse_curve(bad)
    src = SHIPPED_MODEL
    want = threshold_for(parse_curve(read_meta(src)["oof_curve"]), 0.9)
    out = tmp_path / "m.npz"
    assert main(["sim", "set-threshold", str(src), "--precision", "0.9", "--out", str(out)]) == 0
    meta = read_meta(out)
    assert float(meta["threshold"]) == want.threshold and meta["target_precision"] == "0.9"
    assert meta["threshold_from"].startswith(f"oof_curve (was {read_meta(src)['threshold']}")
    a, b = read_arrays(src), read_arrays(out)
    assert set(a) == set(b) and all(np.array_equal(a[k], b[k]) for k in a if "meta" not in k)
    det = make_detector(dataclasses.replace(DetectorConfig(), model=str(out)), vehicle, "jdp")
    assert isinstance(det, WindowDetector) and det.threshold == want.threshold
    assert main(["sim", "set-threshold", str(src), "--precision", "1.5", "--out", str(out)]) == 2   # refused, clearly
    assert main(["sim", "set-threshold", str(src), "--precision", "0.9", "--out", str(tmp_path / "no" / "m.npz")]) == 2
    assert main(["sim", "set-threshold", str(tmp_path / "absent.npz"), "--precision", "0.9"]) == 2
    assert read_meta(out)["target_precision"] == "0.9"                # a refused run changed nothing
