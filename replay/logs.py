"""CAN log files: read any python-can format, write simulated drives.

Reading goes through python-can's readers: candump ``.log`` (also ``.candump``
and ``.txt``; 2–6 decimals, with or without the direction flag), ``.asc``,
``.blf``.  Writing uses python-can's writers for the same formats.  Frames are
yielded as :class:`can.Message`.
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, Generator, Iterator

import can
import cantools
import numpy as np

from dbc import DBC_PATH
from onboard.errors import LogFormatError
from onboard.signals import load_dbc

log = logging.getLogger(__name__)

CANDUMP_SUFFIXES = {".log", ".candump", ".txt"}


def read_log(path: str | Path) -> Iterator[can.Message]:
    """Yield the frames of a log file; an unknown or unreadable file raises :class:`LogFormatError`.

    A corrupt line in a candump file raises in python-can's reader; we catch
    that, log it with the line, and skip it, so one bad line loses nothing else.
    """
    p = Path(path)
    if not p.exists():
        raise LogFormatError(f"{p}: log file not found")
    suffix = p.suffix.lower()
    if suffix in CANDUMP_SUFFIXES:
        yield from _read_candump(p)
        return
    reader: can.io.generic.MessageReader
    try:
        if suffix == ".asc":   # python-can's ASC reader defaults to timestamps relative to the file start
            reader = can.ASCReader(str(p), relative_timestamp=False)
        else:
            reader = can.LogReader(str(p))
    except ValueError as exc:
        raise LogFormatError(f"{p}: {exc}") from None
    try:
        yield from reader
    except Exception as exc:
        raise LogFormatError(f"{p}: cannot read: {exc}") from None
    finally:
        try:
            reader.stop()
        except Exception:
            pass


def _read_candump(p: Path) -> Iterator[can.Message]:
    """python-can's candump reader, restarted past a line it cannot parse: one bad line loses
    nothing else.

    The reader takes its lines from a generator that remembers the last one handed out; when
    python-can raises on a line, that line is logged (with its number) and counted, and a new
    reader carries on from the next line of the same generator.  Good lines pay nothing for the
    check (a line filter in front of the reader cost 7 % of a replay).  Comment lines (``#``)
    are skipped without a warning.  What parses but does not fit the DBC (a payload of the
    wrong length) is the signal tracker's to count.
    """
    fh = p.open("r", errors="replace")
    last: list[Any] = [0, ""]            # number and text of the last line given to python-can

    def lines() -> Generator[str, None, None]:
        for last[0], last[1] in enumerate(fh, 1):
            yield last[1]

    source, bad, failed_at = lines(), 0, -1
    try:
        while True:
            try:
                yield from can.CanutilsLogReader(source)   # type: ignore[arg-type]
                return
            except Exception as exc:                      # python-can raises ValueError, IndexError, ...
                if last[0] == failed_at:                  # not a line's fault: the reader itself fails
                    raise LogFormatError(f"{p}: cannot read: {exc}") from None
                failed_at = last[0]
                text = last[1].strip()
                if text.startswith("#"):
                    continue
                bad += 1
                if bad <= 10:
                    log.warning("%s:%d: not a candump frame (%s), skipped: %r", p, last[0],
                                type(exc).__name__, text[:80])
    finally:
        source.close()
        fh.close()
        if bad:
            log.warning("%s: %d malformed line(s) skipped", p, bad)


class FrameEncoder:
    """Encode contract signals into frames through the DBC by signal name; rolling counters per message."""

    def __init__(self, db: cantools.database.Database | None = None, channel: str = "vcan0", seed: int = 0) -> None:
        self.db = db or load_dbc(DBC_PATH)
        self.channel = channel
        rng = np.random.default_rng(seed)
        self._counters = {m.name: int(rng.integers(0, 16)) for m in self.db.messages}
        self._msgs = {m.name: m for m in self.db.messages}
        self._cname = {m.name: next((s.name for s in m.signals if s.name.endswith("Counter")), None)
                       for m in self.db.messages}

    def encode(self, msg_name: str, t: float, values: dict[str, float], checked: bool = False) -> can.Message:
        """The frame of ``values`` (by signal name) at ``t``, with the message's next rolling counter.
        Values out of the DBC's range raise cantools' ``EncodeError``, unless ``checked``: their
        columns already passed :meth:`check_range`."""
        msg = self._msgs[msg_name]
        cname = self._cname[msg_name]
        if cname is not None:
            values = {**values, cname: self._counters[msg_name] % 16}
            self._counters[msg_name] += 1
        data = msg.encode(values, strict=not checked)
        return can.Message(timestamp=float(t), arbitration_id=msg.frame_id, is_extended_id=False,
                           data=data, dlc=msg.length, channel=self.channel)

    def check_range(self, msg_name: str, columns: dict[str, list[float]]) -> None:
        """Refuse, as cantools' strict encoding would, a column of values (by signal name) any of
        which lies outside its signal's DBC range (the same tolerance of 1e-6 resolutions): one
        check for a whole drive instead of one per frame."""
        msg = self._msgs[msg_name]
        for name, col in columns.items():
            sig = msg.get_signal_by_name(name)
            x = np.asarray(col, float)
            tol = abs(sig.conversion.scale) * 1e-6
            for bound, bad, word in ((sig.minimum, lambda b: x < b - tol, "greater"),
                                     (sig.maximum, lambda b: x > b + tol, "smaller")):
                if bound is not None and (hit := np.nonzero(bad(bound))[0]).size:
                    raise cantools.database.EncodeError(
                        f'Expected signal "{name}" value {word} than or equal to {bound} in message '
                        f'"{msg_name}", but got {col[hit[0]]} (sample {hit[0]}).')


#: per periodic sensor message, its signals and their DBC resolutions (what the encoder rounds to)
SENSOR_SIGNALS: dict[str, dict[str, float]] = {
    "BodyMotion": {"BodyAccelZ": 0.002, "RollRate": 0.0002},
    "VehicleMotion": {"VehicleSpeed": 0.01},
    "SuspensionDeflection": {f"SuspDefl{c}": 5e-5 for c in ("FL", "FR", "RL", "RR")},
    "WheelSpeeds": {f"WheelSpeed{c}": 0.01 for c in ("FL", "FR", "RL", "RR")},
}


def quantised_signals(sig: dict) -> dict[str, dict[str, list[float]]]:
    """Per message, each signal's samples rounded to its DBC resolution, as plain floats (the whole
    drive at once: the same values as rounding sample by sample, at a fraction of the cost)."""
    return {msg: {name: (np.round(np.asarray(sig[name], float) / res) * res).tolist() for name, res in sigs.items()}
            for msg, sigs in SENSOR_SIGNALS.items()}


#: transmit phase of each periodic message within its 10 ms slot
PHASE = {"BodyMotion": 0.0002, "VehicleMotion": 0.0004, "SuspensionDeflection": 0.0006,
         "WheelSpeeds": 0.0008, "DampingModeStatus": 0.0010}


def drive_frames(result, db: cantools.database.Database | None = None, rng_seed: int = 0) -> list[can.Message]:
    """The CAN frames of a simulated drive, encoded through the DBC by signal name.

    Messages go out at their cycle times with a fixed phase per message (later by the drive's
    ``delays_s`` for a message whose sensors were sampled later) and a small timing jitter;
    rolling counters increment per frame.
    """
    enc = FrameEncoder(db, seed=rng_seed)
    rng = np.random.default_rng(rng_seed)
    sig = result.signals
    frames: list[can.Message] = []
    K = len(result.t)
    jitter = rng.uniform(0, 0.0001, K)
    phase = {name: p + getattr(result, "delays_s", {}).get(name, 0.0) for name, p in PHASE.items()}
    cols = quantised_signals(sig)
    for name, col in cols.items():
        enc.check_range(name, col)
    for k in range(K):
        t = result.t[k]
        for name, col in cols.items():
            frames.append(enc.encode(name, t + phase[name] + jitter[k], {s: v[k] for s, v in col.items()},
                                     checked=True))
        if k % 10 == 0:
            frames.append(enc.encode("DampingModeStatus", t + PHASE["DampingModeStatus"] + jitter[k],
                                     {"DampingModeActual": int(sig["DampingModeActual"][k])}))
    for g in range(len(result.gps_t)):
        t = result.gps_t[g] + 0.0003
        frames.append(enc.encode("GpsPosition", t, {"GpsLatitude": float(result.gps["GpsLatitude"][g]),
                                                    "GpsLongitude": float(result.gps["GpsLongitude"][g])}))
        frames.append(enc.encode("GpsStatus", t + 0.0001, {"GpsFixValid": int(result.gps["GpsFixValid"][g])}))
    frames.sort(key=lambda m: m.timestamp)
    return frames


def write_log(frames: list[can.Message], path: str | Path) -> None:
    """Write frames with python-can's writer for the file's suffix (.log/.candump, .asc, .blf)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    suffix = p.suffix.lower()
    writer: can.io.generic.MessageWriter
    if suffix in CANDUMP_SUFFIXES:
        writer = can.CanutilsLogWriter(str(p), channel="vcan0")
    else:
        try:
            writer = can.Logger(str(p))
        except ValueError as exc:
            raise LogFormatError(f"{p}: {exc}") from None
    try:
        for m in frames:
            writer.on_message_received(m)
    finally:
        writer.stop()
