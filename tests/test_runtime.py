"""Live runtime on python-can's virtual bus (real threads, real Notifier): rate keeper, damping
arbitration, the HIL closed loop with the simulated ECU, fault injection, MCAP and the log player."""
from __future__ import annotations

import itertools
import threading
import time

import can
import pytest

from onboard.config import PipelineConfig
from onboard.runtime.bus import BusUnavailable, CanPort
from onboard.runtime.damping import DampingArbiter, FixedModeSource, ModeRequest
from onboard.runtime.live import OnboardRuntime
from onboard.runtime.ratekeeper import Ratekeeper
from onboard.vehicle import load_vehicle
from replay.sim.drive import DriveSpec
from replay.sim.ecu import SimEcu

_chan = itertools.count()


def channel() -> str:
    return f"test-bench-{next(_chan)}-{time.monotonic_ns()}"


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t

    def sleep(self, d: float) -> None:
        self.t += d


def test_ratekeeper_is_drift_free_and_counts_overruns():
    c = FakeClock()
    rk = Ratekeeper(100.0, clock=c, sleep=c.sleep, max_catchup=5)
    first = rk.wait()
    work = [0.002] * 50
    work[10] = 0.025        # one tick takes 2.5 periods
    for w in work:
        c.t += w
        rk.wait()
    # the grid is unchanged by the late tick: deadline k = first + k·T
    assert rk.deadline() == pytest.approx(first + 50 * 0.01)
    assert rk.stats.overruns == 1 and rk.stats.late_wakeups == 0     # the work was late, not the OS
    assert rk.stats.summary()["compute_ms_max"] == pytest.approx(25.0)
    rk.sleep = lambda d: setattr(c, "t", c.t + d + 0.025)              # one sleep overshoots by 2.5 periods
    c.t += 0.002
    rk.wait()
    rk.sleep = c.sleep
    for _ in range(3):                                                 # two catch-up ticks, still late
        c.t += 0.002
        rk.wait()
    assert rk.stats.overruns == 3 and rk.stats.late_wakeups == 2
    c.t += 0.2              # 20 periods behind: the missed ticks are skipped, the phase kept
    d = rk.wait()
    assert rk.stats.skipped >= 14
    assert (d - first) / 0.01 == pytest.approx(round((d - first) / 0.01), abs=1e-6)


def test_ratekeeper_rephase_moves_the_grid_once_and_keeps_it():
    c = FakeClock()
    rk = Ratekeeper(100.0, clock=c, sleep=c.sleep)
    first = rk.wait()
    for _ in range(5):
        rk.wait()
    rk.rephase(0.0042)
    d = rk.wait()
    assert d == pytest.approx(first + 6 * 0.01 + 0.0042)
    for _ in range(10):
        d = rk.wait()
    assert d == pytest.approx(first + 16 * 0.01 + 0.0042)
    assert rk.stats.overruns == 0 and max(abs(j) for j in rk.stats.jitter) < 1e-9
    with pytest.raises(ValueError):
        rk.rephase(0.01)


def test_live_loop_moves_its_ticks_off_the_frames_phase(vehicle):
    """Frames that come at the loop's own tick phase (BodyMotion 0.05 ms before each deadline, with
    0-0.1 ms of jitter) alias: a tick sees one twice, the next none.  After its first second the loop
    moves its grid to the middle of the frames' widest gap; from then on no tick aliases.  The rate
    keeper runs on a simulated clock; frames go through the port's own queue as the Notifier puts them."""
    from replay.logs import drive_frames
    from replay.sim.drive import simulate_drive
    sim = simulate_drive(DriveSpec(duration_s=3.0, speed_mps=10.0, road_class="A", seed=3), vehicle)
    c = FakeClock()
    port = CanPort("virtual", channel())
    try:
        rt = OnboardRuntime(vehicle, PipelineConfig(), port)
        rt.rk = Ratekeeper(100.0, clock=c, sleep=c.sleep)
        rt.clock_offset = 1000.0                                   # the bus clock: the rate keeper's + 1000 s
        shift = 1000.0 + c.t + 0.01 - 0.00005 - float(sim.t[0]) - 0.0002  # BodyMotion (0.2 ms into a slot) at the deadlines
        frames = drive_frames(sim)
        for m in frames:
            m.timestamp += shift
        i, aliased_at = 0, []
        for _ in range(250):
            t = rt.rk.wait() + rt.clock_offset
            while i < len(frames) and frames[i].timestamp <= t:
                port.q.put(frames[i])
                i += 1
            rt.tick(t)
            aliased_at.append(rt.tracker.stats.tick_aliasing)
        assert rt.tick_phase is not None and rt.tick_phase.margin_s > 0.004
        assert aliased_at[99] > 30                                 # before the move: about half the ticks
        assert aliased_at[-1] - aliased_at[110] == 0               # after it: none
        body = rt.db.get_message_by_name("BodyMotion").frame_id
        stamps = [m.timestamp for m in frames if m.arbitration_id == body]
        t_last = rt.rk.deadline() + rt.clock_offset
        assert min(abs(t_last - s) for s in stamps) > 0.004
    finally:
        port.close()


def _live_ticks(vehicle, frames, n_ticks, follow=True, arrive=None, wall=None, setup=None):
    """Run the live loop for ``n_ticks`` on a simulated clock, each tick fed the frames that arrived by
    then (``arrive``: their arrival times on the bus clock; default their stamps), through the port's
    own queue as the Notifier puts them, up to the time the loop actually drains them; the bus clock is the rate keeper's + 1000 s.  ``wall``: the
    host's wall clock as a function of the rate keeper's (default: + 1000 s); ``setup(rt)`` runs first."""
    c = FakeClock()
    port = CanPort("virtual", channel())
    arrive = [m.timestamp for m in frames] if arrive is None else arrive
    try:
        rt = OnboardRuntime(vehicle, PipelineConfig(), port)
        rt.rk = Ratekeeper(100.0, clock=c, sleep=c.sleep)
        rt.clock_offset = 1000.0
        rt.wall = (lambda: c.t + 1000.0) if wall is None else (lambda: wall(c.t))
        if not follow:
            rt._follow = lambda *a: None
        if setup is not None:
            setup(rt)
        i, ticks = 0, []
        for _ in range(n_ticks):
            t = rt.rk.wait() + rt.clock_offset
            rt.check_wall_clock()
            now = rt.rk.clock() + rt.clock_offset          # a late wake-up drains what came by then
            while i < len(frames) and arrive[i] <= now:
                port.q.put(frames[i])
                i += 1
            rt.tick(t)
            ticks.append(t)
        return rt, ticks
    finally:
        port.close()


def test_live_loop_follows_a_message_whose_clock_drifts_onto_its_ticks(vehicle):
    """BodyMotion from an ECU clock 200 ppm slow, 5.5 ms into the slot: the loop chooses its phase from
    the first second (about 2.3 ms from BodyMotion), and the message's phase reaches the ticks some 11 s
    later.  The loop sees the ticks alias and moves its grid to the recent frames' quiet phase (the
    replay's rule): few ticks alias, against a crossing's worth without following, and after the move
    the ticks are clear of BodyMotion's frames again."""
    from dbc import DBC_PATH
    from onboard.signals import load_dbc
    from replay.logs import drive_frames
    from replay.sim.drive import simulate_drive
    sim = simulate_drive(DriveSpec(duration_s=16.0, speed_mps=10.0, road_class="A", seed=3), vehicle)
    frames = drive_frames(sim)
    body = load_dbc(DBC_PATH).get_message_by_name("BodyMotion").frame_id
    t0 = frames[0].timestamp
    shift = 1000.0 + FakeClock().t + 0.01 - float(sim.t[0])
    for m in frames:
        m.timestamp += shift
        if m.arbitration_id == body:
            m.timestamp += 0.0053 + (m.timestamp - shift - t0) * 200e-6
    frames.sort(key=lambda m: m.timestamp)
    rt, ticks = _live_ticks(vehicle, frames, 1580)
    still, _ = _live_ticks(vehicle, frames, 1580, follow=False)
    assert rt.tick_phase is not None and rt.follower is not None and rt.follower.moves >= 1
    assert still.tracker.stats.tick_aliasing >= 15                 # the crossing, unfollowed
    assert rt.tracker.stats.tick_aliasing <= 8
    assert rt.rk.stats.overruns == 0 and rt.rk.stats.skipped == 0
    stamps = [m.timestamp for m in frames if m.arbitration_id == body and ticks[-1] - 1.0 < m.timestamp <= ticks[-1]]
    assert min(min(abs(t - s) for s in stamps) for t in ticks[-100:]) > 0.001


@pytest.fixture(scope="module")
def bump_drive(vehicle):
    from replay.sim.drive import simulate_drive
    return simulate_drive(DriveSpec(duration_s=30, seed=11, speed_mps=10.0, road_class="A"), vehicle)


def _stepped(sim, step_s, at_s):
    """The drive's frames on the bus clock with every stamp from ``at_s`` on ``step_s`` off (the host's wall
    clock stepped, as SocketCAN stamps on it), and the times they arrive (unstepped)."""
    import copy
    from replay.logs import drive_frames
    base = drive_frames(sim)
    shift = 1000.0 + FakeClock().t + 0.01 - float(sim.t[0])
    for m in base:
        m.timestamp += shift
    t_step = base[0].timestamp + at_s
    frames = [m if m.timestamp < t_step else copy.copy(m) for m in base]
    for m in frames:
        if m.timestamp >= t_step:
            m.timestamp += step_s
    return base, frames, [m.timestamp for m in base], t_step


@pytest.mark.parametrize("step_s", [3600.0, -30.0])
def test_live_loop_rides_out_a_step_of_the_wall_clock(vehicle, bump_drive, step_s):
    """10 s into a drive the host's wall clock is stepped (GPS time or NTP arriving after boot): an hour
    forward, or 30 s back.  SocketCAN stamps frames on that clock, the loop's ticks stay on its own.  The
    loop finds the frames' step from their lateness and takes it out of every stamp, so no frame is
    dropped and no signal goes stale; what leaves on the wall clock (reports, the time mode commands are
    judged by) has the step added.  The reports are the unstepped run's, their times moved by the step.
    Without the watch, stepped back, every frame after the step is out of order and detection stops."""
    from onboard.runtime.frameclock import ClockVerdict
    base, frames, arrive, t_step = _stepped(bump_drive, step_s, 10.0)
    wall = lambda mono: mono + 1000.0 + (step_s if mono + 1000.0 >= t_step else 0.0)   # noqa: E731
    asked = []

    class Source:
        def request(self, t):
            asked.append(t)
            return None
    ref, _ = _live_ticks(vehicle, base, 2900)
    rt, ticks = _live_ticks(vehicle, frames, 2900, arrive=arrive, wall=wall,
                            setup=lambda r: setattr(r, "mode_source", Source()))
    assert rt.clock_watch.steps == 1 and rt.frame_shift == pytest.approx(step_s, abs=1e-3)
    assert rt.wall_steps == 1 and rt.wall_step == pytest.approx(step_s)
    st = rt.tracker.stats
    assert st.stale_periods == 0 and st.out_of_order <= 5
    assert rt.pipeline.stats.paused_ticks <= ref.pipeline.stats.paused_ticks + 2
    assert len(ref.reports) >= 3 and any(r.time > t_step for r in ref.reports)
    assert [r.label for r in rt.reports] == [r.label for r in ref.reports]
    for r, q in zip(rt.reports, ref.reports):
        assert r.time == pytest.approx(q.time + (step_s if q.time > t_step else 0.0), abs=0.02)
    assert asked[-1] == pytest.approx(ticks[-1] + step_s) and asked[0] == pytest.approx(ticks[0])
    assert rt.summary()["clock"]["frame_clock_steps"] == 1
    if step_s < 0:                    # the loop shifted the stamps of the frames it was given: take new ones
        _, frames, arrive, _ = _stepped(bump_drive, step_s, 10.0)
        blind, _ = _live_ticks(vehicle, frames, 2900, arrive=arrive, wall=wall,
                               setup=lambda r: setattr(r.clock_watch, "observe", lambda lat: ClockVerdict()))
        assert blind.tracker.stats.out_of_order > 1000 and len(blind.reports) < len(ref.reports)


def test_live_loop_takes_frames_stamped_on_another_clock_from_the_start(vehicle, bump_drive):
    """An interface that stamps frames on a clock of its own, five hours off the host's: the loop shifts
    them onto its own clock at the first ticks, and a sensor that then falls silent still goes stale
    (with the frames' ages negative, it never would)."""
    base, frames, arrive, _ = _stepped(bump_drive, -18000.0, -1.0)
    defl = [i for i, m in enumerate(frames) if m.arbitration_id == 0x110 and arrive[i] > arrive[0] + 15.0]
    keep = set(range(len(frames))) - set(defl)
    frames = [m for i, m in enumerate(frames) if i in keep]
    arrive = [a for i, a in enumerate(arrive) if i in keep]
    rt, _ = _live_ticks(vehicle, frames, 2000, arrive=arrive)
    assert rt.clock_watch.steps == 1 and rt.frame_shift == pytest.approx(-18000.0, abs=0.011)
    assert rt.wall_steps == 0 and rt.tracker.stats.out_of_order == 0
    assert rt.tracker.stats.stale_periods == 1                  # SuspensionDeflection, silent from 15 s


def test_a_loop_that_wakes_late_is_not_taken_for_a_clock_step(vehicle, bump_drive):
    """Every wake-up 25 ms late (a loaded machine): each tick drains frames stamped after its deadline,
    but the newest is as fresh against the time it is drained as ever, so no step is seen, no frame is
    shifted or dropped."""
    from replay.logs import drive_frames
    frames = drive_frames(bump_drive)
    shift = 1000.0 + FakeClock().t + 0.01 - float(bump_drive.t[0])
    for m in frames:
        m.timestamp += shift

    def late(rt):
        c = rt.rk.clock
        rt.rk.sleep = lambda d: setattr(c, "t", c.t + d + 0.025)
    rt, _ = _live_ticks(vehicle, frames, 1500, setup=late)
    assert rt.rk.stats.overruns > 100                            # it is late, and knows it
    assert rt.clock_watch.steps == 0 and rt.frame_shift == 0.0 and rt.tracker.stats.out_of_order == 0


def test_what_the_pipeline_holds_at_the_end_reaches_the_hooks(vehicle, bump_drive):
    """A run stopped just after a pothole, before its window was judged: the end hands its report and
    the last roughness segment to the hooks (the reports file, the uplink) like any tick's, not only
    to the runtime's own list."""
    from onboard.runtime.live import RuntimeHooks
    from replay.logs import drive_frames
    frames = drive_frames(bump_drive)
    shift = 1000.0 + FakeClock().t + 0.01 - float(bump_drive.t[0])
    for m in frames:
        m.timestamp += shift
    got, segs = [], []
    rt, ticks = _live_ticks(vehicle, frames, 2340,
                            setup=lambda r: setattr(r, "hooks", RuntimeHooks(on_report=got.append, on_segment=segs.append)))
    before, seg_before = len(got), len(segs)
    out = rt.finish(ticks[-1])
    assert out.reports and len(got) == before + len(out.reports) and got[-1] is rt.reports[-1]
    assert got[-1].time > ticks[-1] - 1.5                      # the pothole just met
    assert len(segs) == seg_before + 1


def test_frame_clock_watch_tells_a_step_from_a_stall():
    from onboard.runtime.frameclock import FrameClockWatch
    w = FrameClockWatch(0.01)
    assert all(w.observe(0.005 + 1e-4 * (k % 3)).hold is False for k in range(30))
    assert w.typical == pytest.approx(0.0051, abs=1e-4)
    # a stall: one tick drains frames 40 ms newer than its deadline, the next is back to normal
    v = w.observe(-0.035)
    assert v.hold and v.step_s is None
    v = w.observe(0.005)
    assert not v.hold and v.release and v.step_s is None and w.steps == 0
    # a step: two ticks with frames, both 2 s off by the same amount (a tick without frames between)
    assert w.observe(2.005).hold
    v = w.observe(None)
    assert v.hold and not v.release
    v = w.observe(2.0052)
    assert v.step_s == pytest.approx(-2.0, abs=1e-3) and w.steps == 1
    # two candidates that disagree: the first one's frames go in as they were
    w.observe(0.5)
    v = w.observe(-0.7)
    assert v.hold and v.release and v.step_s is None
    with pytest.raises(ValueError):
        FrameClockWatch(0.0)


def test_realtime_loop_undoes_its_scheduling_policy_so_later_threads_do_not_inherit_it():
    import os
    from onboard.runtime.realtime import realtime_loop
    before = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
    seen = {}
    with realtime_loop(priority=10):
        seen["inside"] = os.sched_getscheduler(0)
    after = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
    assert after == before
    th = threading.Thread(target=lambda: seen.setdefault("child", os.sched_getscheduler(0)))
    th.start(); th.join()
    assert seen["child"] == before[0]          # a thread started after the loop is not SCHED_FIFO
    port = CanPort("virtual", channel())
    try:                                        # the simulated ECU run on the calling thread gives it back too
        SimEcu(load_vehicle(), port, DriveSpec(duration_s=2.0, speed_mps=10.0, seed=1)).run(0.05)
    finally:
        port.close()
    assert (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority) == before
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
        os.sched_setscheduler(0, *before[:1], os.sched_param(before[1]))
    except PermissionError:
        return                                  # no CAP_SYS_NICE here: the loop ran at normal priority
    assert seen["inside"] == os.SCHED_FIFO


def test_damping_arbiter_sends_at_10hz_and_on_change_and_falls_back():
    arb = DampingArbiter(n_modes=5, default_mode=2)
    sends = []
    for k in range(100):                      # 1 s at 100 Hz, mode 4 requested and followed
        t = k * 0.01
        d = arb.step(t, ModeRequest(4, t + 0.5), actual=4 if t > 0.05 else 2)
        sends.append(d.send)
    assert sum(sends) == 10 and d.mode == 4 and arb.stats.not_followed == 0
    d = arb.step(1.0, ModeRequest(4, 0.9), actual=4)          # stale request
    assert d.fallback and d.mode == 2 and d.send
    d = arb.step(1.01, None, actual=4)                         # lost source
    assert d.mode == 2 and arb.stats.fallbacks == 1
    for k in range(30):                                        # the damper ignores the change
        arb.step(1.02 + k * 0.01, None, actual=4)
    assert arb.stats.not_followed == 1
    assert arb.step(2.0, ModeRequest(9, 3.0), actual=2).mode == 2   # an invalid mode is not applied


def test_missing_interface_is_a_clear_error():
    with pytest.raises(BusUnavailable, match="interface must be one of"):
        CanPort("udp_multicast", "x")


def _bench(vehicle, mode_source, duration=3.0, silent_window=None, record=None, garbage=False):
    ch = channel()
    ecu_port = CanPort("virtual", ch)
    rt_port = CanPort("virtual", ch)
    ecu = SimEcu(vehicle, ecu_port, DriveSpec(duration_s=duration + 5, speed_mps=10.0, road_class="A", seed=3),
                 actuator_delay_s=0.05)
    rt = OnboardRuntime(vehicle, PipelineConfig(), rt_port, mode_source, record=record)
    ticks = []
    rt.hooks.on_tick = lambda out, r: ticks.append((out.t, out.mode, out.active))
    ecu.start()
    th = threading.Thread(target=rt.run, args=(duration,))
    th.start()
    junk = CanPort("virtual", ch) if garbage else None
    t0 = time.monotonic()
    while th.is_alive():
        el = time.monotonic() - t0
        if silent_window is not None:
            if silent_window[0] <= el < silent_window[1]:
                ecu.silent |= {"BodyMotion"}
            else:
                ecu.silent.discard("BodyMotion")
        if junk is not None and 0.5 < el < 2.0:
            junk.send(can.Message(arbitration_id=0x100, data=b"\xff" * 3, is_extended_id=False))            # wrong DLC on a known ID
            junk.send(can.Message(arbitration_id=0x6A5, data=b"\x00" * 8, is_extended_id=False))            # unknown ID
        time.sleep(0.005)
    th.join()
    ecu.stop()
    for p in (ecu_port, rt_port) + ((junk,) if junk else ()):
        p.close()
    return rt, ecu, ticks


def test_closed_loop_mode_change_reaches_plant_and_estimator(vehicle):
    src = FixedModeSource(4)
    rt, ecu, ticks = _bench(vehicle, src, duration=2.5)
    assert ecu.stats.mode_history and ecu.stats.mode_history[0][1] == 4     # the damper applied it
    assert rt.pipeline._mode == 4                                            # DampingModeActual fed back
    assert any(m == 4 and active for _, m, active in ticks)                  # the estimator ran with c_s of mode 4
    assert rt.arbiter.commanded == 4


def test_loss_of_mode_source_falls_back_to_default(vehicle):
    class Dropping(FixedModeSource):
        def request(self, t):
            return super().request(t) if time.monotonic() < self.until else None
    src = Dropping(4)
    src.until = time.monotonic() + 1.2
    rt, ecu, ticks = _bench(vehicle, src, duration=3.0)
    modes = [m for _, m in ecu.stats.mode_history]
    assert modes[:2] == [4, vehicle.default_mode]
    assert rt.arbiter.stats.fallbacks == 1 and rt.pipeline._mode == vehicle.default_mode


def test_sensor_silent_then_back_and_garbage_frames(vehicle):
    rt, ecu, ticks = _bench(vehicle, FixedModeSource(2), duration=4.0, silent_window=(1.0, 3.0), garbage=True)
    st = rt.pipeline.stats
    assert st.pauses >= 1 and st.restarts >= 1
    # about 2 s at 100 Hz; this machine's scheduler can stall a sleeping thread for 100+ ms (ticks skipped)
    assert 100 <= st.paused_ticks <= 260
    assert ticks[-1][2]                                  # active again at the end
    assert rt.tracker.stats.bad_dlc > 0 and rt.tracker.stats.unknown_id > 0


def test_live_mcap_recording_replays_to_the_same_detections(tmp_path, vehicle):
    """A live run recorded to MCAP replays tick for tick: the same ŵ at every tick, the same reports."""
    import json

    import numpy as np
    from mcap.reader import make_reader

    from onboard.replay_run import replay_file
    rec = tmp_path / "live.mcap"
    rt, ecu, ticks = _bench(vehicle, FixedModeSource(2), duration=2.5, record=str(rec))
    assert rec.stat().st_size > 10_000
    with open(rec, "rb") as fh:
        recorded = [json.loads(m.data) for _s, _c, m in make_reader(fh).iter_messages(topics=["/v2c2v/tick"])]
    again = replay_file(rec, vehicle, PipelineConfig(), keep_traces=True)
    assert again.pipeline.ticks == rt.pipeline.stats.ticks == len(recorded)
    w_live = np.array([r.get("w_hat", [np.nan, np.nan]) for r in recorded], float)
    assert np.isfinite(w_live).sum() > 200
    assert np.array_equal(np.nan_to_num(w_live, nan=-9), np.nan_to_num(again.traces["w"], nan=-9))
    assert [r.to_dict() for r in again.reports] == [r.to_dict() for r in rt.reports]


def test_mcap_is_a_python_can_log_and_foxglove_readable(tmp_path, vehicle):
    from mcap.reader import make_reader

    from onboard.replay_run import replay_file
    from replay.logs import drive_frames, write_log
    from replay.sim.drive import simulate_drive
    sim = simulate_drive(DriveSpec(duration_s=20, seed=8, speed_mps=10.0), vehicle)
    log = tmp_path / "d.log"
    write_log(drive_frames(sim), log)
    rec = tmp_path / "d.mcap"
    first = replay_file(log, vehicle, PipelineConfig(), record=rec)
    assert sum(1 for _ in can.LogReader(str(rec))) == first.frames
    second = replay_file(rec, vehicle, PipelineConfig())
    assert [r.to_dict() for r in second.reports] == [r.to_dict() for r in first.reports]
    with open(rec, "rb") as fh:
        summary = make_reader(fh).get_summary()
    encs = {c.topic: c.message_encoding for c in summary.channels.values()}
    assert encs == {"/can/frames": "json", "/v2c2v/tick": "json", "/v2c2v/report": "json"}
    assert {s.encoding for s in summary.schemas.values()} == {"jsonschema"}


def test_player_keeps_recorded_timing(tmp_path, vehicle):
    from replay.logs import drive_frames, write_log
    from replay.player import play
    from replay.sim.drive import simulate_drive
    sim = simulate_drive(DriveSpec(duration_s=3, seed=2, speed_mps=10.0), vehicle)
    frames = drive_frames(sim)
    log = tmp_path / "p.log"
    write_log(frames, log)
    ch = channel()
    tx, rx = CanPort("virtual", ch), CanPort("virtual", ch)
    t0 = time.monotonic()
    n = play(log, tx, speed=4.0)
    elapsed = time.monotonic() - t0
    time.sleep(0.1)
    got = rx.drain()
    tx.close(); rx.close()
    span = frames[-1].timestamp - frames[0].timestamp
    assert n == len(frames) == len(got)
    assert span / 4.0 * 0.8 < elapsed < span / 4.0 * 1.5 + 0.3
