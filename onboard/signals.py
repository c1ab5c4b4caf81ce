"""CAN frames → decoded signals → one snapshot per loop tick.

:class:`SignalTracker` is the project's frame parser, modelled on opendbc's
``can/parser.py``: one state per message (last receive time, rolling counter,
counts of errors), time always given by the caller (the frame's own timestamp
in replay, the bus timestamp live), so replay is deterministic.  Nothing here
raises on a bad frame: wrong DLC, undecodable payload, a value out of the DBC
range or NaN, an unknown ID, a counter jump are counted (and logged once in a
while), and the frame's values are not used.

A signal is *stale* when its message has not been received for
``stale_periods`` (3) cycle times; :meth:`SignalTracker.snapshot` gives the
latest value, its age and validity of every tracked signal at a tick.
"""
from __future__ import annotations

import logging
import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Callable, Iterable, Literal, Mapping, NamedTuple

import cantools

log = logging.getLogger(__name__)


@dataclass
class Conversion:
    """How one contract signal is computed from a decoded source signal: ``value·scale + offset``."""

    source_message: str
    source_signal: str
    scale: float = 1.0
    offset: float = 0.0
    remove_gravity: bool = False      # subtract 9.80665 m/s² after scaling (accelerometers that report g)


@dataclass
class MessageState:
    """Per-message bookkeeping (opendbc-style)."""

    name: str
    frame_id: int
    cycle_s: float
    dlc: int
    counter_signal: str | None
    last_t: float | None = None
    last_counter: int | None = None
    frames: int = 0
    errors: Counter = field(default_factory=Counter)
    stale_since: float | None = None
    since_tick: int = 0             # frames applied since the last snapshot
    aliased: int = 0                # ticks of its own cycle that saw it twice or not at all


class SignalValue(NamedTuple):
    """One signal in a snapshot (a tuple: built for every signal on every tick)."""

    value: float
    age_s: float
    valid: bool


_NEVER_SEEN = SignalValue(math.nan, math.inf, False)
_NOTHING_HELD: frozenset[str] = frozenset()


class Snapshot:
    """Latest value and age of every tracked signal at time ``t`` (built once per tick and only read
    after: a plain slotted class, since a frozen dataclass's ``__init__`` costs a tick ~1 µs more)."""

    __slots__ = ("t", "values", "held")

    def __init__(self, t: float, values: Mapping[str, SignalValue], held: frozenset[str] = frozenset()) -> None:
        self.t = t
        self.values = values
        #: signals of the tick's cycle whose message gave no frame for this tick (the value repeats)
        self.held = held

    def __repr__(self) -> str:
        return f"Snapshot(t={self.t!r}, values={dict(self.values)!r})"

    def __getitem__(self, name: str) -> SignalValue:
        return self.values[name]

    def value(self, name: str, default: float = math.nan) -> float:
        sv = self.values.get(name)
        return sv[0] if sv is not None and sv[2] else default

    def valid(self, name: str) -> bool:
        sv = self.values.get(name)
        return sv is not None and sv[2]


@dataclass
class TrackerStats:
    frames: int = 0
    unknown_id: int = 0
    unused: int = 0
    bad_dlc: int = 0
    decode_error: int = 0
    out_of_range: int = 0
    nan: int = 0
    counter_jump: int = 0
    counter_repeat: int = 0
    out_of_order: int = 0
    stale_periods: int = 0
    remote_or_error_frames: int = 0
    tick_aliasing: int = 0          # ticks at which a message of the tick's cycle gave two frames or none

    @property
    def decode_errors(self) -> int:
        return self.bad_dlc + self.decode_error + self.out_of_range + self.nan

    def as_dict(self) -> dict[str, int]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


class SignalTracker:
    """Decode frames with a DBC and keep the latest valid value of each wanted signal.

    ``wanted`` maps output signal names to a :class:`Conversion` (for a foreign
    DBC through a signal map) or is a list of names decoded directly from the
    DBC (the project's own).
    """

    def __init__(self, db: cantools.database.Database, wanted: Iterable[str] | Mapping[str, Conversion],
                 stale_periods: float = 3.0, default_cycle_s: float = 0.01, auxiliary: Iterable[str] = ()) -> None:
        """``auxiliary``: wanted signals that only a side job reads (the yaw rate of a GPS outage's
        bridge): a message that carries nothing else is decoded and goes stale as any other, but
        the tick phase does not avoid its frames (:meth:`fast_ids`) and a tick that got two or none
        of them is not counted in ``tick_aliasing``."""
        self.db = db
        self.stale_periods = stale_periods
        if isinstance(wanted, Mapping):
            conv = dict(wanted)
        else:
            conv = {}
            for name in wanted:
                msg = _message_of(db, name)
                conv[name] = Conversion(msg.name, name)
        self.conversions = conv
        self.stats = TrackerStats()
        self._by_id: dict[int, tuple[MessageState, list[tuple[str, Conversion]], cantools.database.Message]] = {}
        for out, c in conv.items():
            try:
                msg = db.get_message_by_name(c.source_message)
            except KeyError:
                raise ValueError(f"signal {out!r}: message {c.source_message!r} not in the DBC") from None
            if c.source_signal not in [s.name for s in msg.signals]:
                raise ValueError(f"signal {out!r}: {c.source_signal!r} not in message {msg.name}")
            if msg.frame_id not in self._by_id:
                cycle = (msg.cycle_time or 0) / 1000.0 or default_cycle_s
                counter = next((s.name for s in msg.signals if s.name.endswith("Counter") and s.length == 4), None)
                self._by_id[msg.frame_id] = (MessageState(msg.name, msg.frame_id, cycle, msg.length, counter), [], msg)
            self._by_id[msg.frame_id][1].append((out, c))
        self._ranges = {}
        for fid, (_, outs, msg) in self._by_id.items():
            for out, c in outs:
                s = msg.get_signal_by_name(c.source_signal)
                self._ranges[out] = (s.minimum, s.maximum)
        # per message, what update() needs, flat: (state, decode, counter signal, [(output, source signal,
        # min, max, scale, offset, gravity removed)]) — the per-frame path reads no attribute it can avoid
        self._fast: dict[int, tuple] = {
            fid: (st, msg.decode, st.counter_signal,
                  tuple((out, c.source_signal, *self._ranges[out], c.scale, c.offset, c.remove_gravity)
                        for out, c in outs))
            for fid, (st, outs, msg) in self._by_id.items()}
        self._known_ids = {m.frame_id for m in db.messages}
        aux = set(auxiliary)
        #: messages carrying only auxiliary signals
        self.auxiliary_ids = frozenset(fid for fid, (_, outs, _) in self._by_id.items()
                                       if all(out in aux for out, _ in outs))
        # per message: its state, how old its last frame may be before it is stale, its signals' names
        self._snap_plan = tuple((st, self.stale_periods * st.cycle_s + 1e-9, tuple(n for n, _ in outs),
                                 fid in self.auxiliary_ids)
                                for fid, (st, outs, _) in self._by_id.items())
        self._latest: dict[str, tuple[float, float]] = {}    # name -> (value, t)
        self._last_snap_t = -math.inf
        self._unknown_logged: set[int] = set()
        self._warn_budget = 50

    # ------------------------------------------------------------------ input
    @property
    def message_states(self) -> list[MessageState]:
        return [st for st, _, _ in self._by_id.values()]

    def _warn(self, msg: str, *args: object) -> None:
        if self._warn_budget > 0:
            self._warn_budget -= 1
            log.warning(msg + ("" if self._warn_budget else " (further warnings suppressed)"), *args)

    def update(self, t: float, arbitration_id: int, data: bytes | bytearray,
               is_extended: bool = False, is_remote: bool = False, is_error: bool = False) -> None:
        """Apply one frame received at time ``t`` (the flags may be given by position: the replay's
        per-frame path)."""
        stats = self.stats
        stats.frames += 1
        if is_remote or is_error:
            stats.remote_or_error_frames += 1
            return
        entry = self._fast.get(arbitration_id) if not is_extended else None
        if entry is None:
            if not is_extended and arbitration_id in self._known_ids:
                stats.unused += 1          # in the DBC, but no signal of it is wanted
                return
            stats.unknown_id += 1
            if arbitration_id not in self._unknown_logged and len(self._unknown_logged) < 20:
                self._unknown_logged.add(arbitration_id)
                log.debug("ignoring frames with unknown ID 0x%X", arbitration_id)
            return
        st, decode, counter_signal, outs = entry
        if not (-math.inf < t < math.inf):             # NaN fails both comparisons
            stats.decode_error += 1
            return
        if st.last_t is not None and t < st.last_t:
            stats.out_of_order += 1
            st.errors["out_of_order"] += 1
            return
        if len(data) != st.dlc:
            stats.bad_dlc += 1
            st.errors["bad_dlc"] += 1
            self._warn("0x%X %s: DLC %d, expected %d; frame ignored", arbitration_id, st.name, len(data), st.dlc)
            return
        try:
            decoded = decode(bytes(data), decode_choices=False)
        except Exception as exc:  # cantools raises several types on bad payloads
            stats.decode_error += 1
            st.errors["decode_error"] += 1
            self._warn("0x%X %s: cannot decode (%s); frame ignored", arbitration_id, st.name, exc)
            return
        if counter_signal is not None:
            cnt = int(decoded[counter_signal])
            last = st.last_counter
            if last is not None:
                delta = (cnt - last) % 16
                if delta == 0:
                    stats.counter_repeat += 1
                    st.errors["counter_repeat"] += 1
                    return            # a repeated frame carries nothing new
                if delta != 1:
                    stats.counter_jump += 1
                    st.errors["counter_jump"] += 1
            st.last_counter = cnt
        values: list[tuple[str, float]] = []
        for out, src, lo, hi, scale, offset, gravity in outs:
            raw = decoded[src]
            try:
                raw = float(raw)
            except (TypeError, ValueError):
                stats.decode_error += 1
                return
            if raw != raw:
                stats.nan += 1
                st.errors["nan"] += 1
                return
            if (lo is not None and raw < lo - 1e-9) or (hi is not None and raw > hi + 1e-9):
                stats.out_of_range += 1
                st.errors["out_of_range"] += 1
                self._warn("0x%X %s.%s = %g outside [%s, %s]; frame ignored", arbitration_id, st.name,
                           src, raw, lo, hi)
                return
            val = raw * scale + offset
            if gravity:
                val -= 9.80665
            values.append((out, val))
        latest = self._latest
        for out, val in values:
            latest[out] = (val, t)
        st.last_t = t
        st.frames += 1
        st.since_tick += 1
        if st.stale_since is not None:
            log.info("%s back after %.2f s", st.name, t - st.stale_since)
            st.stale_since = None

    def counter_follows(self, arbitration_id: int, data: bytes | bytearray,
                        is_extended: bool = False) -> tuple[float, float] | Literal[False] | None:
        """If this frame's rolling counter is the next after its message's last one: that last frame's
        time and the message's cycle; False where it is not; None where it cannot say (the message
        has no counter, is not tracked or not seen yet, or the frame does not decode).  Does not apply
        the frame.
        A log's clock that steps between two frames leaves the counters running; a real gap breaks
        them, but for a gap of a whole number of counter wraps (:mod:`onboard.logclock`)."""
        entry = None if is_extended else self._fast.get(arbitration_id)
        if entry is None:
            return None
        st, decode, counter_signal, _ = entry
        if counter_signal is None or st.last_counter is None or st.last_t is None or len(data) != st.dlc:
            return None
        try:
            cnt = int(decode(bytes(data), decode_choices=False)[counter_signal])
        except Exception:       # cantools raises several types on bad payloads
            return None
        return (st.last_t, st.cycle_s) if (cnt - st.last_counter) % 16 == 1 else False

    def fast_ids(self, max_cycle_s: float) -> set[int]:
        """IDs of the tracked messages sent at least every ``max_cycle_s`` (those a tick must not alias)."""
        return {st.frame_id for st in self.message_states
                if st.cycle_s <= max_cycle_s and st.frame_id not in self.auxiliary_ids}

    # ----------------------------------------------------------------- output
    def snapshot(self, t: float) -> Snapshot:
        """Latest value, age and validity of each signal at tick time ``t``.

        A message whose cycle is the time since the last snapshot should have given one frame
        since; a tick that got two or none of a message not stale counts in ``tick_aliasing``:
        its frames straddle the tick phase (:mod:`onboard.runtime.tickphase`), or one was lost.
        A tick that got none lists the message's signals in :attr:`Snapshot.held` (their values
        repeat the last sample)."""
        out: dict[str, SignalValue] = {}
        latest = self._latest
        make = tuple.__new__               # SignalValue(...) without the NamedTuple call overhead
        dt, self._last_snap_t = t - self._last_snap_t, t
        aliased = False
        held: list[str] | None = None
        for st, limit, names, aux in self._snap_plan:
            last = st.last_t
            if last is None:
                for name in names:
                    out[name] = _NEVER_SEEN
                continue
            ok = t - last <= limit
            n, st.since_tick = st.since_tick, 0
            if n != 1 and ok and not aux and abs(dt - st.cycle_s) < 0.25 * st.cycle_s:
                aliased = True
                st.aliased += 1
                if n == 0:
                    held = (held or []) + list(names)
                if st.aliased in (100, 10_000):
                    log.warning("%s (0x%X): %d ticks saw it twice or not at all: its frames come at the tick's "
                                "phase", st.name, st.frame_id, st.aliased)
            if not ok and st.stale_since is None:
                st.stale_since = last
                self.stats.stale_periods += 1
                log.warning("%s (0x%X) stale: no frame for %.3f s", st.name, st.frame_id, t - last)
            for name in names:
                v = latest.get(name)
                out[name] = _NEVER_SEEN if v is None else make(SignalValue, (v[0], t - v[1], ok))
        if aliased:
            self.stats.tick_aliasing += 1
        return Snapshot(t, out, frozenset(held) if held else _NOTHING_HELD)


def _message_of(db: cantools.database.Database, signal: str) -> cantools.database.Message:
    for m in db.messages:
        if any(s.name == signal for s in m.signals):
            return m
    raise ValueError(f"signal {signal!r} is in no message of the DBC")


def load_dbc(path) -> cantools.database.Database:
    """Load a DBC non-strictly (foreign DBCs often overlap signals); a bad file raises ValueError."""
    try:
        db = cantools.database.load_file(str(path), strict=False)
    except FileNotFoundError:
        raise ValueError(f"{path}: DBC file not found") from None
    except Exception as exc:
        raise ValueError(f"{path}: cannot load DBC: {exc}") from None
    if not isinstance(db, cantools.database.can.Database):       # a diagnostics (.cdd) file loads too
        raise ValueError(f"{path}: not a CAN database (DBC, KCD, SYM or ARXML)")
    return db


#: type of a frame source in replay: yields (t, id, data, is_extended, is_remote, is_error)
FrameSource = Callable[[], Iterable[tuple[float, int, bytes, bool, bool, bool]]]
