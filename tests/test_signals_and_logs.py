"""Bad CAN input is counted, never a crash; log readers take every python-can format and candump variant."""
from __future__ import annotations

import math

import can
import numpy as np
import pytest

from onboard.config import PipelineConfig
from onboard.pipeline import OnboardPipeline
from onboard.replay_run import make_tracker, replay_frames
from onboard.signals import SignalTracker
from replay.logs import drive_frames, read_log, write_log
from replay.sim.drive import DriveSpec, simulate_drive


def _enc(db, msg, **vals):
    m = db.get_message_by_name(msg)
    base = {s.name: 0 for s in m.signals}
    base.update(vals)
    return m.frame_id, m.encode(base)


def test_tracker_counts_bad_frames_and_keeps_last_good_value(db):
    tr = SignalTracker(db, ["VehicleSpeed", "BodyAccelZ", "RollRate"])
    fid, data = _enc(db, "VehicleMotion", VehicleSpeed=10.0, VehicleMotionCounter=0)
    tr.update(0.00, fid, data)
    assert tr.snapshot(0.005).value("VehicleSpeed") == pytest.approx(10.0)
    tr.update(0.01, fid, data[:5])                       # wrong DLC
    tr.update(0.012, 0x7FF, b"\x00" * 8)                 # unknown ID
    tr.update(0.013, 0x120, b"\x00" * 8)                 # in the DBC, not wanted
    _, d2 = _enc(db, "VehicleMotion", VehicleSpeed=12.0, VehicleMotionCounter=5)
    tr.update(0.02, fid, d2)                             # counter jump 0 -> 5 (value still good)
    tr.update(0.03, fid, d2)                             # repeated counter: a duplicate, ignored
    raw = bytearray(d2); raw[0] = 0xFF; raw[1] = 0xFF    # 655.35 m/s: outside the DBC range
    raw[7] = (raw[7] & 0x0F) | (6 << 4)
    tr.update(0.04, fid, bytes(raw))
    tr.update(0.001, fid, d2)                            # out of order
    st = tr.stats
    assert (st.bad_dlc, st.unknown_id, st.unused, st.counter_jump, st.counter_repeat, st.out_of_range,
            st.out_of_order) == (1, 1, 1, 1, 1, 1, 1)
    snap = tr.snapshot(0.045)
    assert snap.value("VehicleSpeed") == pytest.approx(12.0)
    # stale after 3 cycle times without a frame, with its age
    snap = tr.snapshot(0.02 + 0.031)
    assert not snap.valid("VehicleSpeed") and snap["VehicleSpeed"].age_s == pytest.approx(0.031)
    assert not snap.valid("BodyAccelZ") and math.isinf(snap["BodyAccelZ"].age_s)


def test_nan_and_remote_frames(db):
    from onboard.signals import Conversion
    tr = SignalTracker(db, {"VehicleSpeed": Conversion("VehicleMotion", "VehicleSpeed")})
    tr.update(0.0, 0x101, b"", is_remote=True)
    tr.update(float("nan"), 0x101, b"\x00" * 8)
    assert tr.stats.remote_or_error_frames == 1 and tr.stats.decode_error == 1


@pytest.fixture(scope="module")
def short_drive(vehicle):
    return simulate_drive(DriveSpec(duration_s=30, seed=11, speed_mps=10.0, road_class="A"), vehicle)


def _replay(frames, vehicle, cfg=None):
    cfg = cfg or PipelineConfig()
    return replay_frames(frames, vehicle, cfg, make_tracker(vehicle, cfg))


def test_silent_sensor_pauses_detection_and_resumes(vehicle, short_drive):
    frames = drive_frames(short_drive)
    t0 = frames[0].timestamp
    gap = [m for m in frames if not (m.arbitration_id == 0x110 and 10 <= m.timestamp - t0 < 12)]
    res = _replay(gap, vehicle)
    assert res.pipeline.pauses == 1 and res.pipeline.restarts == 1
    assert 195 <= res.pipeline.paused_ticks <= 205
    assert res.signals.stale_periods >= 1


def test_fault_injection_never_crashes(vehicle, short_drive):
    rng = np.random.default_rng(5)
    frames = drive_frames(short_drive)
    bad = []
    for m in frames:
        r = rng.random()
        if r < 0.02:
            continue                                              # dropped
        elif r < 0.03:
            bad.append(m)                                         # duplicated
        elif r < 0.04:
            m = can.Message(timestamp=m.timestamp, arbitration_id=m.arbitration_id,
                            data=bytes(rng.integers(0, 256, 8, dtype=np.uint8)))   # garbage on a known ID
        elif r < 0.05:
            bad.append(can.Message(timestamp=m.timestamp, arbitration_id=int(rng.integers(0x300, 0x7FF)),
                                   data=b"\x01\x02"))            # unknown IDs
        bad.append(m)
    res = _replay(bad, vehicle)
    assert res.frames == len(bad)
    s = res.signals
    assert s.unknown_id > 0 and s.counter_jump > 0 and s.counter_repeat > 0
    for r in res.reports:
        assert r.label


def test_replay_is_deterministic(vehicle, short_drive):
    frames = drive_frames(short_drive)
    a = [r.to_dict() for r in _replay(frames, vehicle).reports]
    b = [r.to_dict() for r in _replay(frames, vehicle).reports]
    assert a == b and a


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf"])
def test_log_formats_round_trip(tmp_path, short_drive, suffix):
    frames = drive_frames(short_drive)[:3000]
    p = tmp_path / f"d{suffix}"
    write_log(frames, p)
    back = list(read_log(p))
    assert len(back) == len(frames)
    assert [m.arbitration_id for m in back] == [m.arbitration_id for m in frames]
    assert bytes(back[-1].data) == bytes(frames[-1].data)
    # ASC keeps absolute time only to its header's date precision: compare within the file there
    ref = back[0].timestamp - frames[0].timestamp if suffix == ".asc" else 0.0
    assert back[-1].timestamp - ref == pytest.approx(frames[-1].timestamp, abs=1e-5)


def test_candump_variants(tmp_path, caplog):
    p = tmp_path / "v.candump"
    p.write_text("# recorded on the bench\n"
                 "(1484869955.91) can1 101#E803000000000000\n"
                 "(1484869955.920) can1 101#E803000000000010 R\n"
                 "\n"
                 "(1484869955.930000) vcan0 101#E803000000000020 T\n"
                 "not a frame at all\n"
                 "(1484869955.94) can0 10G#00\n"
                 "(1484869955.945) can0\n"
                 "(1484869955.950001) can0 101#E803000000000030\n")
    with caplog.at_level("WARNING", logger="replay.logs"):
        msgs = list(read_log(p))
    assert [round(m.timestamp, 6) for m in msgs] == [1484869955.91, 1484869955.92, 1484869955.93, 1484869955.950001]
    warned = [r.getMessage() for r in caplog.records]
    # each bad line named by its number, the comment not at all, and the count at the end
    assert [w.split(":")[1] for w in warned[:-1]] == ["6", "7", "8"], warned
    assert "3 malformed line(s)" in warned[-1]


def test_missing_and_unknown_log_files(tmp_path):
    from onboard.errors import LogFormatError
    with pytest.raises(LogFormatError, match="not found"):
        list(read_log(tmp_path / "nope.log"))
    (tmp_path / "x.weird").write_text("hello")
    with pytest.raises(LogFormatError):
        list(read_log(tmp_path / "x.weird"))


def test_wanted_signals_follow_vehicle_sensors(vehicle):
    assert OnboardPipeline.wanted_signals(vehicle)[:3] == ["SuspDeflFL", "BodyAccelZ", "RollRate"]


def test_replay_ticks_hold_every_sample_once_on_a_drift_free_grid(vehicle):
    """The messages (all sent in the first millisecond of each slot, with 0–0.1 ms jitter) must not
    straddle the ticks: every tick holds the next sample of every channel, none repeated or skipped,
    the tick times lie on first frame + φ + k·T without drift over the drive, and φ, chosen from
    the first second, is more than 4 ms from every fast frame's phase."""
    from replay.sim.drive import DriveSpec, simulate_drive
    from replay.sim.template_bank import pipeline_rows
    channels = ("SuspDeflFL", "BodyAccelZ", "RollRate")
    sim = simulate_drive(DriveSpec(duration_s=60.0, seed=31, road_class="B"), vehicle, vehicle)
    t, x = pipeline_rows(sim, vehicle, channels)
    frames = drive_frames(sim)
    first = frames[0].timestamp
    phi = (t[0] - first) % 0.01
    k = np.round((t - first - phi) / 0.01)
    assert np.max(np.abs(t - (first + phi + 0.01 * k))) < 1e-6
    assert np.all(np.diff(k) == 1)
    fast = make_tracker(vehicle, PipelineConfig()).fast_ids(0.015)
    ph = np.array([(m.timestamp - first - phi) % 0.01 for m in frames if m.arbitration_id in fast])
    assert np.min(np.minimum(ph, 0.01 - ph)) > 0.004
    # each tick holds the sample sent just before it: the simulator's own values, up to the DBC resolution
    idx = np.searchsorted(sim.t, t) - 1
    for j, (c, res) in enumerate(zip(channels, (5e-5, 0.002, 0.0002))):
        err = np.abs(x[:, j] - sim.signals[c][idx])
        assert np.max(err) <= res / 2 + 1e-9, c


def test_quiet_phase_ticks_in_the_middle_of_the_widest_gap():
    from onboard.runtime.tickphase import quiet_phase
    T = 0.01
    clustered = 100.0 + np.concatenate([k * T + np.array([0.0002, 0.0004, 0.0006]) for k in range(50)])
    p = quiet_phase(clustered, 100.0002, T)                  # phases 0, 0.2, 0.4 ms: the gap 0.4 … 10 ms
    assert p.offset_s == pytest.approx(0.0052) and p.margin_s == pytest.approx(0.0048) and p.frames == 150
    wrap = np.array([0.0095, 0.0195, 0.0005, 0.0105])        # across the period's end: gap 0.5 … 9.5 ms
    assert quiet_phase(wrap, 0.0, T).offset_s == pytest.approx(0.005)
    spread = np.array([0.0, 0.0025, 0.005, 0.0072])           # the widest gap: 7.2 … 10 ms
    assert quiet_phase(spread, 0.0, T).offset_s == pytest.approx(0.0086)
    two = np.array([0.0, 0.005, 0.0101, 0.0151])            # two gaps of ~5 ms: the one closing the first slot
    assert quiet_phase(two, 0.0, T).offset_s == pytest.approx(0.0075, abs=1e-4)
    same = np.full(20, 3.0)                                   # two-decimal timestamps: all one phase
    assert quiet_phase(same, 3.0, T).offset_s == pytest.approx(0.005)
    assert quiet_phase(np.array([np.nan, np.inf]), 0.0, T).offset_s == pytest.approx(0.005)
    at_origin = quiet_phase(np.array([0.005, 0.015]), 0.0, T)  # the middle falls on the origin's phase
    assert at_origin.offset_s == pytest.approx(T)
    with pytest.raises(ValueError):
        quiet_phase(clustered, 0.0, 0.0)


def test_follow_phase_moves_later_only_when_clearly_farther_and_the_follower_waits_for_aliasing():
    from onboard.runtime.tickphase import RECHECK_ALIASED, RECHECK_TICKS, PhaseFollower, follow_phase
    T = 0.01
    frames = np.concatenate([k * T + np.array([0.0002, 0.0052]) for k in range(100)])   # phases 0.2 and 5.2 ms
    # ticks at 5.0 ms sit on the second message: move to the latest of the two 5 ms gaps' middles, 7.7 ms
    mv = follow_phase(frames, 0.0, 0.005, T)
    assert mv is not None and mv.delay_s == pytest.approx(0.0027) and mv.was_margin_s == pytest.approx(0.0002)
    assert mv.margin_s == pytest.approx(0.0025)
    assert follow_phase(frames, 0.0, 0.0077, T) is None              # already in the middle
    assert follow_phase(frames, 0.0, 0.0072, T) is None              # 2 ms away: not 1 ms short of the best
    back = follow_phase(frames, 0.0, 0.0099, T)                       # the best lies earlier: wrap forward
    assert back is not None and 0.0 <= back.delay_s < T and (0.0099 + back.delay_s) % T == pytest.approx(0.0077)
    assert follow_phase(np.array([np.nan]), 0.0, 0.005, T) is None
    f = PhaseFollower(T, 1.0, 2)
    for t in frames:
        f.frame(float(t))
    assert len(f.recent) == 200
    moves = [f.tick(aliased, 0.0, 0.005) for aliased in range(RECHECK_TICKS)]   # one more aliased each tick
    assert moves[:-1] == [None] * (RECHECK_TICKS - 1) and moves[-1] is not None and f.moves == 1
    quiet = [f.tick(RECHECK_TICKS - 1 + (RECHECK_ALIASED - 1), 0.0, 0.005) for _ in range(RECHECK_TICKS)]
    assert quiet == [None] * RECHECK_TICKS                            # fewer than RECHECK_ALIASED new: stay
    with pytest.raises(ValueError):
        PhaseFollower(0.0, 1.0, 2)


def test_a_message_on_the_first_frames_half_period_is_not_aliased(vehicle, short_drive):
    """BodyMotion sent 5.2 ms into the slot lies where a grid anchored half a period after the first
    frame would tick: with its 0–0.1 ms jitter that tick would see it now twice, now not at all (the
    old rule, ``phase_probe_s = 0``). The tick phase chosen from the frames keeps every sample
    once, and the replay reports what the unshifted log gives."""
    import copy
    import dataclasses
    db = make_tracker(vehicle, PipelineConfig()).db
    body = db.get_message_by_name("BodyMotion").frame_id
    frames = drive_frames(short_drive)
    shifted = []
    for m in frames:
        if m.arbitration_id == body:
            m = copy.copy(m)
            m.timestamp += 0.0052
        shifted.append(m)
    shifted.sort(key=lambda m: m.timestamp)
    cfg = PipelineConfig()
    old = dataclasses.replace(cfg, runtime=dataclasses.replace(cfg.runtime, phase_probe_s=0.0))
    base, new, anchored = _replay(frames, vehicle), _replay(shifted, vehicle), _replay(shifted, vehicle, old)
    assert base.signals.tick_aliasing == 0 and new.signals.tick_aliasing == 0
    assert anchored.signals.tick_aliasing > 0.25 * anchored.pipeline.ticks
    a, b = base.reports, new.reports
    assert a and [r.label for r in a] == [r.label for r in b]
    assert max(abs(x.lat - y.lat) + abs(x.lon - y.lon) for x, y in zip(a, b)) < 1e-6


def test_lost_accelerometer_frames_do_not_make_false_reports(vehicle):
    """3 % of the BodyMotion frames lost: each tick that misses one holds the last accelerometer and
    roll-rate sample, which the whitened templates read as a spike (4 false reports on this drive
    before); the learned decision's window fills held samples in once the next comes, and the
    replay reports what the whole log gives."""
    sim = simulate_drive(DriveSpec(duration_s=30, seed=12, speed_mps=15.0, road_class="B"), vehicle)
    frames = drive_frames(sim)
    body = make_tracker(vehicle, PipelineConfig()).db.get_message_by_name("BodyMotion").frame_id
    rng = np.random.default_rng(1)
    lost = [m for m in frames if not (m.arbitration_id == body and rng.random() < 0.03)]
    a, b = _replay(frames, vehicle), _replay(lost, vehicle)
    assert b.signals.tick_aliasing > 20 and b.signals.counter_jump > 20
    assert a.reports and [r.label for r in a.reports] == [r.label for r in b.reports]
    assert max(abs(x.lat - y.lat) + abs(x.lon - y.lon) for x, y in zip(a.reports, b.reports)) < 1e-5


def test_simulator_samples_the_deflections_later_when_asked(vehicle):
    """``DriveSpec.defl_delay_s``: the deflection sensors sampled (and their message sent) later than the
    body sensors, as on a car whose suspension ECU samples on its own; the same road and noise draws."""
    import dataclasses
    spec = DriveSpec(duration_s=10, seed=21, speed_mps=15.0, road_class="B")
    a = simulate_drive(spec, vehicle)
    b = simulate_drive(dataclasses.replace(spec, defl_delay_s=0.005), vehicle)
    q = a.truth_traces["q1"]                        # the front-left deflection at the sample times, noise-free
    mid = (q[:-1] + q[1:]) / 2                      # half a period later, about
    qb, qa = b.signals["SuspDeflFL"][:-1], a.signals["SuspDeflFL"][:-1]
    assert np.sqrt(np.mean((qb - mid) ** 2)) < 0.5 * np.sqrt(np.mean((qb - q[:-1]) ** 2))
    assert np.sqrt(np.mean((qa - q[:-1]) ** 2)) < 0.5 * np.sqrt(np.mean((qa - mid) ** 2))
    assert np.array_equal(a.signals["BodyAccelZ"], b.signals["BodyAccelZ"])
    ids = {m.name: m.frame_id for m in make_tracker(vehicle, PipelineConfig()).db.messages}

    def phase(result, name):
        st = np.array([m.timestamp for m in drive_frames(result) if m.arbitration_id == ids[name]])
        return float(np.median(st - result.t[: len(st)]))
    assert phase(b, "SuspensionDeflection") - phase(a, "SuspensionDeflection") == pytest.approx(0.005, abs=1e-6)
    assert phase(b, "BodyMotion") == pytest.approx(phase(a, "BodyMotion"), abs=1e-9)
    with pytest.raises(ValueError, match="defl_delay_s"):
        simulate_drive(dataclasses.replace(spec, defl_delay_s=0.01), vehicle)


def test_short_bursts_of_lost_frames_resume_without_a_restart(vehicle):
    """Every frame lost for 60 ms four times: detection pauses each time (the signals go 3 periods
    stale), then estimator and detector go on from their state (``coast_s``) and the replay reports
    what the whole log gives. With ``coast_s = 0`` each burst restarts the estimator and blinds the
    detector for its 2 s warm-up."""
    import dataclasses
    sim = simulate_drive(DriveSpec(duration_s=30, seed=12, speed_mps=15.0, road_class="B"), vehicle)
    frames = drive_frames(sim)
    t0 = frames[0].timestamp
    starts = [t0 + x for x in (3.0, 8.5, 13.0, 21.0)]     # away from the drive's features
    lost = [m for m in frames if not any(s <= m.timestamp < s + 0.06 for s in starts)]
    cfg = PipelineConfig()
    a, b = _replay(frames, vehicle), _replay(lost, vehicle)
    assert b.pipeline.pauses == 4 and b.pipeline.resumes == 4 and b.pipeline.restarts == 0
    assert a.reports and [r.label for r in a.reports] == [r.label for r in b.reports]
    assert max(abs(x.lat - y.lat) + abs(x.lon - y.lon) for x, y in zip(a.reports, b.reports)) < 1e-5
    never = dataclasses.replace(cfg, runtime=dataclasses.replace(cfg.runtime, coast_s=0.0))
    c = _replay(lost, vehicle, never)
    assert c.pipeline.restarts == 4 and c.pipeline.resumes == 0
    def found_at(res, t: float) -> bool:
        return any(abs(r.time - (t0 + t)) < 0.5 for r in res.reports)
    assert found_at(a, 22.5) and not found_at(c, 22.5)     # the large pothole at 22.5 s fell in a warm-up


def test_replay_follows_a_message_whose_clock_drifts_onto_the_tick_phase(vehicle, short_drive, caplog):
    """BodyMotion from a clock 300 ppm slow, starting 4 ms into the slot: it reaches the tick phase
    chosen from the first second about 10 s in. The replay sees the ticks alias and moves its grid
    to the recent frames' quiet phase, so only a few ticks alias and the reports are the whole log's."""
    import copy
    import logging
    frames = drive_frames(short_drive)
    body = make_tracker(vehicle, PipelineConfig()).db.get_message_by_name("BodyMotion").frame_id
    t0 = frames[0].timestamp
    drifting = []
    for m in frames:
        if m.arbitration_id == body:
            m = copy.copy(m)
            m.timestamp += 0.0038 + (m.timestamp - t0) * 300e-6
        drifting.append(m)
    drifting.sort(key=lambda m: m.timestamp)
    with caplog.at_level(logging.INFO, logger="onboard.replay_run"):
        a, b = _replay(frames, vehicle), _replay(drifting, vehicle)
    assert any("drifted onto the tick phase" in r.message for r in caplog.records)
    assert 0 < b.signals.tick_aliasing < 20
    assert a.reports and [r.label for r in a.reports] == [r.label for r in b.reports]


def test_phase_probe_reads_a_bounded_head_and_loses_no_frame():
    """A log whose timestamps never advance (broken) must not be read whole into memory by the
    probe: it stops at PROBE_MAX_FRAMES, and every frame still comes out, in order."""
    from onboard.replay_run import PROBE_MAX_FRAMES, probe_phase
    n = PROBE_MAX_FRAMES + 500
    consumed = []

    def source():
        for k in range(n):
            consumed.append(k)
            yield can.Message(timestamp=5.0, arbitration_id=0x100, data=bytes([k % 256]) * 8)
    frames, phase = probe_phase(source(), 0.01, 1.0, {0x100})
    assert len(consumed) == PROBE_MAX_FRAMES and phase.offset_s == pytest.approx(0.005)
    out = list(frames)
    assert len(out) == n and [m.data[0] for m in out[:300]] == [k % 256 for k in range(300)]


def _clock_stepped(frames, step_s, at_s, drop_s=0.0):
    """The frames with every stamp from ``at_s`` into the log on ``step_s`` off (the logging computer's
    wall clock stepped), the ``drop_s`` before the step lost."""
    import copy
    t0 = frames[0].timestamp
    out = []
    for m in frames:
        rel = m.timestamp - t0
        if at_s - drop_s <= rel < at_s:
            continue
        if rel >= at_s:
            m = copy.copy(m)
            m.timestamp += step_s
        out.append(m)
    return out


@pytest.mark.parametrize("step_s", [56 * 365.25 * 86400 + 0.437, -30.0, 5.0])
def test_replay_takes_a_step_of_the_logs_clock_out(vehicle, short_drive, tmp_path, step_s):
    """A candump log whose computer's wall clock was stepped 10 s in (GPS time arriving after a boot in
    1970; or NTP setting it back, or on): the frames' rolling counters run on across the step, so the
    replay joins the drive where it left off instead of ticking through the jump (for decades: for
    ever) or dropping every later frame as out of order (back).  The reports are the unstepped log's,
    each timed on the log's own clock of its moment."""
    frames = drive_frames(short_drive)
    t_step = frames[0].timestamp + 10.0
    ref = _replay(frames, vehicle)
    path = tmp_path / "stepped.log"        # as candump writes it (python-can's writer clamps a stamp back)
    path.write_text("".join(f"({m.timestamp:.6f}) vcan0 {m.arbitration_id:03X}#{m.data.hex().upper()}\n"
                            for m in _clock_stepped(frames, step_s, 10.0)))
    from onboard.replay_run import replay_file
    got = replay_file(path, vehicle, PipelineConfig())
    assert len(got.clock_steps) == 1 and got.clock_steps[0].continuous
    assert got.summary()["clock_steps"] == 1
    assert got.signals.out_of_order == 0 and got.pipeline.paused_ticks == ref.pipeline.paused_ticks
    assert len(ref.reports) >= 3 and any(r.time > t_step for r in ref.reports)
    assert [r.label for r in got.reports] == [r.label for r in ref.reports]
    for r, q in zip(got.reports, ref.reports):
        assert r.time == pytest.approx(q.time + (step_s if q.time >= t_step else 0.0), abs=0.002)
        assert abs(r.lat - q.lat) + abs(r.lon - q.lon) < 1e-6
    assert got.duration_s == pytest.approx(ref.duration_s, abs=0.02)


def test_replay_keeps_a_real_gap_and_restarts_after_a_step_the_counters_cannot_join(vehicle, short_drive):
    """3 s of frames lost (the counters break, the stamps go on): a gap, ticked through as logged, with
    detection paused; so is 1.6 s lost, 160 frames of each message, after which every counter follows
    again (a whole number of wraps).  Half a second lost *and* the clock stepped an hour on: the counters cannot join
    the two, so the replay starts the second stretch 2 s after the first (a pause and a fresh start),
    not an hour on.  A lone frame stamped 50 s back is dropped and counted."""
    import copy
    frames = drive_frames(short_drive)
    ref = _replay(frames, vehicle)
    gap = _replay(_clock_stepped(frames, 0.0, 13.0, drop_s=3.0), vehicle)
    assert gap.clock_steps == [] and gap.pipeline.paused_ticks > 250
    assert [r.label for r in gap.reports] == [r.label for r in ref.reports]
    hour = _replay(_clock_stepped(frames, 3600.0, 13.0, drop_s=0.5), vehicle)
    assert len(hour.clock_steps) == 1 and not hour.clock_steps[0].continuous
    assert hour.pipeline.paused_ticks < 400 and hour.duration_s == pytest.approx(ref.duration_s + 1.5, abs=0.1)
    assert [r.label for r in hour.reports] == [r.label for r in ref.reports]
    assert hour.reports[-1].time == pytest.approx(ref.reports[-1].time + 3600.0, abs=0.01)
    cycles = {m.frame_id: m.cycle_time / 1000.0 for m in make_tracker(vehicle, PipelineConfig()).db.messages
              if m.cycle_time}
    t0, drop, n_seen = frames[0].timestamp, set(), {}
    for j, m in enumerate(frames):             # 1.6 s of every message: 160 frames at 100 Hz, 16 at 10 Hz
        if m.timestamp - t0 >= 11.4 and m.arbitration_id in cycles:
            n = n_seen.get(m.arbitration_id, 0)
            if n < round(1.6 / cycles[m.arbitration_id]):
                drop.add(j)
            n_seen[m.arbitration_id] = n + 1
    wraps = _replay([m for j, m in enumerate(frames) if j not in drop], vehicle)
    assert wraps.clock_steps == [] and wraps.pipeline.paused_ticks > 100     # every counter follows: still a gap
    stray = frames[:500] + [copy.copy(frames[500])] + frames[501:]
    stray[500].timestamp -= 50.0
    one = _replay(stray, vehicle)
    assert one.clock_steps == [] and one.signals.out_of_order == 1
    assert [r.time for r in one.reports] == [r.time for r in ref.reports]


def test_counter_follows_tells_the_next_frame_by_its_rolling_counter(vehicle, short_drive):
    frames = drive_frames(short_drive)
    tr = make_tracker(vehicle, PipelineConfig())
    body = tr.db.get_message_by_name("BodyMotion").frame_id
    ms = [m for m in frames if m.arbitration_id == body][:18]
    assert tr.counter_follows(body, ms[0].data) is None               # nothing seen yet
    tr.update(ms[0].timestamp, body, ms[0].data)
    assert tr.counter_follows(body, ms[1].data) == (ms[0].timestamp, pytest.approx(0.01))
    assert tr.counter_follows(body, ms[2].data) is False              # one skipped: not the next
    assert tr.counter_follows(body, ms[17].data) is not None          # 16 skipped: the counter wraps
    assert tr.counter_follows(body, b"\x00") is None and tr.counter_follows(0x7FF, ms[1].data) is None


def test_quantised_signals_round_each_sample_to_its_dbc_resolution():
    """drive_frames quantises a whole drive at once: every sample is what rounding it alone to the
    DBC resolution gives, and what the DBC decodes back from the frame."""
    import cantools

    from replay.logs import DBC_PATH, SENSOR_SIGNALS, FrameEncoder, quantised_signals
    rng = np.random.default_rng(3)
    sig = {name: rng.uniform(0, 40, 200) if name.startswith(("Vehicle", "Wheel")) else rng.normal(0, 0.02, 200)
           for sigs in SENSOR_SIGNALS.values() for name in sigs}
    q = quantised_signals(sig)
    db = cantools.database.load_file(str(DBC_PATH))
    enc = FrameEncoder(db)
    for msg, sigs in SENSOR_SIGNALS.items():
        for k in range(200):
            values = {name: q[msg][name][k] for name in sigs}
            assert values == {name: float(np.round(sig[name][k] / res) * res) for name, res in sigs.items()}
            back = db.decode_message(msg, bytes(enc.encode(msg, 0.0, values).data))
            assert all(back[name] == pytest.approx(v, abs=res * 1e-6) for (name, res), v
                       in zip(sigs.items(), values.values()))


def test_range_check_of_a_drive_refuses_what_strict_encoding_refuses():
    """FrameEncoder.check_range (drive_frames' one check per drive) refuses a column holding a value
    out of the DBC's range as cantools' strict encoding refuses its frame, and passes the range ends."""
    import cantools

    from replay.logs import FrameEncoder
    enc = FrameEncoder()
    sig = enc.db.get_message_by_name("BodyMotion").get_signal_by_name("BodyAccelZ")
    ok = {"BodyAccelZ": [0.0, sig.minimum, sig.maximum], "RollRate": [0.0, 0.0, 0.0]}
    enc.check_range("BodyMotion", ok)
    for bad in (sig.maximum + 0.01, sig.minimum - 0.01):
        with pytest.raises(cantools.database.EncodeError, match="BodyAccelZ.*sample 1"):
            enc.check_range("BodyMotion", {"BodyAccelZ": [0.0, bad, 0.0], "RollRate": [0.0] * 3})
        with pytest.raises(cantools.database.EncodeError, match="BodyAccelZ"):
            enc.encode("BodyMotion", 0.0, {"BodyAccelZ": bad, "RollRate": 0.0})
