"""MCAP recording and reading of CAN frames and the runtime's derived signals.

Channels (JSON messages with JSON-schema schemas, so Foxglove opens them without plug-ins):

* ``/can/frames`` — every raw frame: ``timestamp`` (s), ``id``, ``extended``, ``dlc``,
  ``data`` (hex), ``tick`` (index of the loop tick the frame was applied before);
* ``/v2c2v/tick`` — per tick: ``t``, ``tick``, ``active``, ``x_hat`` [q1, q2, ż, θ̇],
  ``w_hat`` [v̂₁, v̂₂], ``mode`` and, live, ``lag_ms``;
* ``/v2c2v/report`` — every anomaly report (the contract's JSON).

:class:`McapReader` is registered with python-can's ``can.io.message_reader``
entry point for ``.mcap`` (and :class:`McapWriter` with ``can.io.message_writer``),
so ``can.LogReader``, ``can_logconvert`` and ``v2c2v onboard replay`` take MCAP
like any other log.  :func:`read_schedule` gives the frames grouped by the
tick they were applied before, so a replay of a recording reproduces its
detections exactly.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Iterator

import can
from can.io.generic import BinaryIOMessageReader
from mcap.reader import make_reader
from mcap.writer import Writer

FRAME_TOPIC = "/can/frames"
TICK_TOPIC = "/v2c2v/tick"
REPORT_TOPIC = "/v2c2v/report"

_FRAME_SCHEMA: dict[str, Any] = {
    "title": "v2c2v.CanFrame", "type": "object",
    "properties": {"timestamp": {"type": "number"}, "id": {"type": "integer"}, "extended": {"type": "boolean"},
                   "dlc": {"type": "integer"}, "data": {"type": "string"}, "tick": {"type": "integer"}},
}
_TICK_SCHEMA: dict[str, Any] = {
    "title": "v2c2v.Tick", "type": "object",
    "properties": {"t": {"type": "number"}, "tick": {"type": "integer"}, "active": {"type": "boolean"},
                   "x_hat": {"type": "array", "items": {"type": "number"}},
                   "w_hat": {"type": "array", "items": {"type": "number"}},
                   "mode": {"type": "integer"}, "lag_ms": {"type": "number"}},
}
_REPORT_SCHEMA: dict[str, Any] = {
    "title": "v2c2v.AnomalyReport", "type": "object",
    "properties": {k: {"type": t} for k, t in [("schema", "integer"), ("report_id", "string"),
                                                ("vehicle_id", "string"), ("time", "number"), ("lat", "number"),
                                                ("lon", "number"), ("label", "string"), ("speed_mps", "number"),
                                                ("peak_left_mps", "number"), ("peak_right_mps", "number")]},
}


class McapRecorder:
    """Write frames, ticks and reports into one MCAP file."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = self.path.open("wb")
        self._w = Writer(self._fh)
        self._w.start(profile="", library="v2c2v")
        self._ch = {}
        for topic, schema in ((FRAME_TOPIC, _FRAME_SCHEMA), (TICK_TOPIC, _TICK_SCHEMA), (REPORT_TOPIC, _REPORT_SCHEMA)):
            sid = self._w.register_schema(name=schema["title"], encoding="jsonschema",
                                          data=json.dumps(schema).encode())
            self._ch[topic] = self._w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        self.tick_index = 0
        self._seq = 0

    def _add(self, topic: str, t: float, payload: dict[str, Any]) -> None:
        ns = max(int(round(t * 1e9)), 0)
        self._w.add_message(channel_id=self._ch[topic], log_time=ns, publish_time=ns, sequence=self._seq,
                            data=json.dumps(payload, separators=(",", ":")).encode())
        self._seq += 1

    def frame(self, msg: can.Message) -> None:
        self._add(FRAME_TOPIC, msg.timestamp, {"timestamp": msg.timestamp, "id": msg.arbitration_id,
                                               "extended": bool(msg.is_extended_id), "dlc": msg.dlc,
                                               "data": bytes(msg.data).hex(), "tick": self.tick_index})

    def tick(self, out, lag_ms: float | None = None) -> None:
        p = {"t": out.t, "tick": self.tick_index, "active": bool(out.active), "mode": int(out.mode)}
        if out.x_hat is not None:
            p["x_hat"] = [float(v) for v in out.x_hat]
            p["w_hat"] = [float(v) for v in out.w_hat]
        if lag_ms is not None:
            p["lag_ms"] = lag_ms
        self._add(TICK_TOPIC, out.t, p)
        for r in out.reports:
            self._add(REPORT_TOPIC, out.t, r.to_dict())
        self.tick_index += 1

    def close(self) -> None:
        self._w.finish()
        self._fh.close()


def _frames(path: str | Path) -> Iterator[tuple[can.Message, int]]:
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        for _schema, _channel, message in reader.iter_messages(topics=[FRAME_TOPIC], log_time_order=False):
            d = json.loads(message.data)
            data = bytes.fromhex(d["data"])
            yield (can.Message(timestamp=float(d["timestamp"]), arbitration_id=int(d["id"]),
                               is_extended_id=bool(d.get("extended", False)), dlc=int(d.get("dlc", len(data))),
                               data=data), int(d.get("tick", -1)))


def read_schedule(path: str | Path) -> tuple[list[float], list[list[can.Message]]] | None:
    """Tick times and the frames applied before each, or ``None`` for a file without ticks."""
    ticks: dict[int, float] = {}
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        for _s, _c, message in reader.iter_messages(topics=[TICK_TOPIC], log_time_order=False):
            d = json.loads(message.data)
            ticks[int(d["tick"])] = float(d["t"])
    if not ticks:
        return None
    n = max(ticks) + 1
    groups: list[list[can.Message]] = [[] for _ in range(n + 1)]
    for msg, k in _frames(path):
        groups[min(max(k, 0), n)].append(msg)
    times = [ticks.get(k, float("nan")) for k in range(n)]
    return times, groups


def read_reports(path: str | Path) -> list[dict]:
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        return [json.loads(m.data) for _s, _c, m in reader.iter_messages(topics=[REPORT_TOPIC], log_time_order=False)]


class McapReader(BinaryIOMessageReader):
    """python-can reader for the ``/can/frames`` channel of a v2c2v MCAP file."""

    def __init__(self, file, **kwargs: Any) -> None:  # noqa: ARG002
        super().__init__(file, mode="rb")
        self._path = getattr(self.file, "name", file)

    def __iter__(self) -> Iterator[can.Message]:
        for msg, _ in _frames(self._path):
            yield msg
        self.stop()


class McapWriter(can.io.generic.BinaryIOMessageWriter):
    """python-can writer: frames into ``/can/frames`` (for ``can_logconvert``)."""

    def __init__(self, file, **kwargs: Any) -> None:  # noqa: ARG002
        path = file if isinstance(file, (str, Path)) else file.name
        self._rec = McapRecorder(path)
        self.file = None      # type: ignore[assignment]  # the recorder owns the file: python-can's stop() closes none

    def on_message_received(self, msg: can.Message) -> None:
        self._rec.frame(msg)

    def stop(self) -> None:
        self._rec.close()
