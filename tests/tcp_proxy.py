"""A loopback TCP proxy for link tests: adds delay, cuts connections, or black-holes them."""
from __future__ import annotations

import random
import socket
import threading
import time


class ChaosProxy:
    def __init__(self, target_port: int, delay_s: float = 0.0) -> None:
        self.target = ("127.0.0.1", target_port)
        self.delay_s = delay_s
        self.mode = "pass"            # "pass", "blackhole" (silently swallow), "cut" (refuse and close)
        self._lsock = socket.socket()
        self._lsock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._lsock.bind(("127.0.0.1", 0))
        self._lsock.listen(64)
        self.port = self._lsock.getsockname()[1]
        self._conns: list[socket.socket] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        threading.Thread(target=self._accept, daemon=True).start()
        self.down_time = 0.0

    def _accept(self) -> None:
        while not self._stop.is_set():
            try:
                c, _ = self._lsock.accept()
            except OSError:
                return
            if self.mode == "cut":
                c.close()
                continue
            try:
                u = socket.create_connection(self.target, timeout=2)
            except OSError:
                c.close()
                continue
            with self._lock:
                self._conns += [c, u]
            for a, b in ((c, u), (u, c)):
                threading.Thread(target=self._pipe, args=(a, b), daemon=True).start()

    def _pipe(self, a: socket.socket, b: socket.socket) -> None:
        try:
            while not self._stop.is_set():
                data = a.recv(65536)
                if not data:
                    break
                if self.mode == "blackhole":
                    continue
                if self.delay_s:
                    time.sleep(self.delay_s)
                b.sendall(data)
        except OSError:
            pass
        finally:
            for s in (a, b):
                try:
                    s.close()
                except OSError:
                    pass

    def cut_all(self) -> None:
        with self._lock:
            for s in self._conns:
                try:
                    s.shutdown(socket.SHUT_RDWR)
                    s.close()
                except OSError:
                    pass
            self._conns.clear()

    def chaos(self, duration_s: float, down_fraction: float = 0.3, period_s: float = 1.0, seed: int = 0) -> threading.Thread:
        """For ``duration_s``, be down (cut or black-holed, at random) ``down_fraction`` of each period."""
        rng = random.Random(seed)

        def run() -> None:
            t_end = time.monotonic() + duration_s
            while time.monotonic() < t_end and not self._stop.is_set():
                up = period_s * (1 - down_fraction)
                self.mode = "pass"
                time.sleep(up)
                self.mode = rng.choice(["cut", "blackhole"])
                if self.mode == "cut":
                    self.cut_all()
                time.sleep(period_s * down_fraction)
                self.down_time += period_s * down_fraction
                if self.mode == "blackhole":
                    self.cut_all()       # the black hole ends as a dead connection the client must detect
            self.mode = "pass"
        t = threading.Thread(target=run, daemon=True)
        t.start()
        return t

    def close(self) -> None:
        self._stop.set()
        self._lsock.close()
        self.cut_all()
