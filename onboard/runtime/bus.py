"""Thin CAN bus adapter: python-can bus + Notifier thread + a frame queue.

Frame reception runs on python-can's :class:`~can.Notifier` thread, so the
loop never blocks on the bus: each tick drains what has arrived.  Errors
(bus-off, a failing send, a missing interface) are logged and counted, never
raised into the loop.  SocketCAN needs the interface up, e.g.::

    sudo modprobe vcan && sudo ip link add dev vcan0 type vcan && sudo ip link set up vcan0

python-can's ``virtual`` interface works without any kernel module (tests, demo).
"""
from __future__ import annotations

import logging
import queue
from dataclasses import dataclass
from typing import Any

import can

log = logging.getLogger(__name__)

INTERFACES = ("socketcan", "virtual")


class BusUnavailable(RuntimeError):
    """The interface cannot be opened (missing module, no such device, permissions)."""


@dataclass
class BusStats:
    received: int = 0
    sent: int = 0
    send_errors: int = 0
    error_frames: int = 0
    queue_overflows: int = 0
    bus_errors: int = 0


class _QueueListener(can.Listener):
    def __init__(self, q: "queue.Queue[can.Message]", stats: BusStats) -> None:
        self.q = q
        self.stats = stats

    def on_message_received(self, msg: can.Message) -> None:
        self.stats.received += 1
        if msg.is_error_frame:
            self.stats.error_frames += 1
        try:
            self.q.put_nowait(msg)
        except queue.Full:
            self.stats.queue_overflows += 1

    def on_error(self, exc: Exception) -> None:
        self.stats.bus_errors += 1
        log.error("CAN receive error: %s", exc)


class CanPort:
    """Open ``interface``/``channel``; receive on a Notifier thread; send without raising."""

    def __init__(self, interface: str, channel: str, bitrate: int = 500_000, queue_size: int = 100_000,
                 receive_own_messages: bool = False) -> None:
        if interface not in INTERFACES:
            raise BusUnavailable(f"interface must be one of {', '.join(INTERFACES)}, got {interface!r}")
        self.stats = BusStats()
        kwargs: dict[str, Any] = {"receive_own_messages": receive_own_messages}
        if interface == "virtual":
            kwargs["preserve_timestamps"] = False
        try:
            self.bus = can.Bus(interface=interface, channel=channel, **kwargs)
        except (OSError, can.CanError, ImportError, ValueError) as exc:
            hint = (" (create it: sudo ip link add dev vcan0 type vcan && sudo ip link set up vcan0)"
                    if interface == "socketcan" else "")
            raise BusUnavailable(f"cannot open {interface} channel {channel!r}: {exc}{hint}") from None
        self.q: "queue.Queue[can.Message]" = queue.Queue(maxsize=queue_size)
        self.notifier = can.Notifier(self.bus, [_QueueListener(self.q, self.stats)], timeout=0.05)

    def drain(self, max_frames: int = 100_000) -> list[can.Message]:
        out: list[can.Message] = []
        try:
            while len(out) < max_frames:
                out.append(self.q.get_nowait())
        except queue.Empty:
            pass
        return out

    def send(self, msg: can.Message) -> bool:
        try:
            self.bus.send(msg, timeout=0.005)
            self.stats.sent += 1
            return True
        except (can.CanError, OSError) as exc:
            self.stats.send_errors += 1
            if self.stats.send_errors <= 10:
                log.warning("CAN send failed (%s): %s", hex(msg.arbitration_id), exc)
            return False

    def close(self) -> None:
        try:
            self.notifier.stop()
        finally:
            self.bus.shutdown()
