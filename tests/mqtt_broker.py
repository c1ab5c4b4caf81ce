"""A real Mosquitto on a free loopback port, started and stopped by tests (never the system one)."""
from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from pathlib import Path


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Broker:
    def __init__(self, extra_conf: str = "", persistence: bool = True, autostart: bool = True) -> None:
        exe = shutil.which("mosquitto") or "/usr/sbin/mosquitto"
        if not os.path.exists(exe):
            raise RuntimeError("mosquitto is not installed (apt-get install mosquitto)")
        self.exe = exe
        self.port = free_port()
        # mosquitto started as root drops to its own user: the folder must be reachable and writable by it
        self.dir = Path(tempfile.mkdtemp(prefix="v2c2v-mqtt-", dir="/tmp"))
        os.chmod(self.dir, 0o777)
        self.conf = self.dir / "mosquitto.conf"
        lines = [f"listener {self.port} 127.0.0.1", "log_dest stderr", "log_type error", "log_type warning",
                 "max_queued_messages 1000000", "max_inflight_messages 0"]
        if persistence:
            lines += ["persistence true", f"persistence_location {self.dir}/", "autosave_interval 100",
                      "autosave_on_changes true"]
        if "allow_anonymous" not in extra_conf and "password_file" not in extra_conf:
            lines.append("allow_anonymous true")
        self.conf.write_text("\n".join(lines) + "\n" + extra_conf + "\n")
        os.chmod(self.conf, 0o644)
        self.proc: subprocess.Popen | None = None
        if autostart:
            self.start()

    @property
    def url(self) -> str:
        return f"mqtt://127.0.0.1:{self.port}"

    def start(self) -> None:
        self.proc = subprocess.Popen([self.exe, "-c", str(self.conf)], stdout=subprocess.DEVNULL,
                                     stderr=open(self.dir / "broker.log", "ab"))
        t0 = time.monotonic()
        while time.monotonic() - t0 < 10:
            try:
                with socket.create_connection(("127.0.0.1", self.port), timeout=0.2):
                    return
            except OSError:
                if self.proc.poll() is not None:
                    raise RuntimeError(f"mosquitto exited: {(self.dir / 'broker.log').read_text()[-500:]}")
                time.sleep(0.05)
        raise RuntimeError("mosquitto did not start")

    def stop(self, sig: int = signal.SIGTERM) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.proc = None

    def restart(self, sig: int = signal.SIGTERM) -> None:
        self.stop(sig)
        self.start()

    def close(self) -> None:
        self.stop()
        shutil.rmtree(self.dir, ignore_errors=True)
