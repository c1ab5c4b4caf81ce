"""The window detector's record of judged candidates and benchmarks/cloud_prior.py's bound."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

from onboard.config import PipelineConfig
from onboard.detection.window import JudgedCandidate, WindowDetector
from onboard.pipeline import OnboardPipeline
from onboard.replay_run import make_tracker, replay_frames
from onboard.vehicle import load_vehicle
from replay.logs import drive_frames
from replay.sim.drive import DriveSpec, simulate_drive


@pytest.fixture(scope="module")
def cloud_prior():
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import cloud_prior
    return cloud_prior


def test_recording_the_judged_candidates_changes_no_report():
    v, cfg = load_vehicle(), PipelineConfig()
    frames = drive_frames(simulate_drive(DriveSpec(duration_s=40.0, seed=11, road_class="B"), v, v))
    plain = replay_frames(frames, v, cfg, make_tracker(v, cfg))
    pipe = OnboardPipeline(v, cfg)
    assert isinstance(pipe.detector, WindowDetector) and pipe.detector.threshold is not None
    pipe.detector.judged = []
    recorded = replay_frames(frames, v, cfg, make_tracker(v, cfg), pipeline=pipe)
    assert [r.to_dict() for r in recorded.reports] == [r.to_dict() for r in plain.reports] and plain.reports
    judged = pipe.detector.judged
    assert 0 < len(judged) <= pipe.detector.stats.candidates
    accepted = [c for c in judged if c.p >= pipe.detector.threshold]
    assert len(accepted) == pipe.detector.stats.accepted and len(judged) > len(accepted)
    # every report is one of the accepted candidates, at its onset time
    times = {round(c.t_onset, 6) for c in accepted}
    assert all(round(r.time, 6) in times for r in plain.reports)


def test_the_prior_lowers_the_threshold_only_near_a_known_anomaly(cloud_prior):
    c = lambda t, s, p: JudgedCandidate(t, s, p, "small_pothole_left")
    judged = [c(10.0, 100.0, 0.15), c(20.0, 200.0, 0.15), c(30.0, 300.0, 0.9)]
    truth = [(10.0, 10.0), (20.0, 10.0), (30.0, 10.0)]        # (time, speed): anomalies at 100, 200, 300 m
    none = cloud_prior.reports(judged, [], 0.45, 0.1, 8.0, 3.5)
    assert [r.s for r in none] == [300.0] and cloud_prior.matched(none, truth) == (1, 0)
    one = cloud_prior.reports(judged, [truth[0]], 0.45, 0.1, 8.0, 3.5)
    assert [r.s for r in one] == [100.0, 300.0] and cloud_prior.matched(one, truth) == (2, 0)
    # a known anomaly 1 s (10 m) away is out of an 8 m radius
    assert [r.s for r in cloud_prior.reports(judged, [(11.0, 10.0)], 0.45, 0.1, 8.0, 3.5)] == [300.0]
    # a report matching nothing is a false one
    assert cloud_prior.matched([c(50.0, 500.0, 0.9)], truth) == (0, 1)


@pytest.mark.parametrize("argv", [["--drives", "0"], ["--off", "1.5"], ["--known", "x"], ["--known", "0"],
                                  ["--known-threshold", "1"], ["--radius", "-2"], ["--jobs", "0"]])
def test_cloud_prior_refuses_bad_arguments(cloud_prior, argv, capsys):
    with pytest.raises(SystemExit) as e:
        cloud_prior.main(argv)
    assert e.value.code == 2 and "--" in capsys.readouterr().err
