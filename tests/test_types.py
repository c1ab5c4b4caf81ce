"""The packages' type hints hold: mypy, configured in ``pyproject.toml`` ([tool.mypy]), finds no error
in ``onboard``, ``gateway`` or ``replay``.  A hint that lies (an optional value used as if always set,
a detector called with arguments it does not take) fails here, not in a car.

mypy runs in its own process: in this one it would leave its heap and garbage-collector settings
behind, and a later live-loop test would pay for them in skipped ticks."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def test_the_packages_type_check(tmp_path: Path) -> None:
    run = subprocess.run([sys.executable, "-m", "mypy", "--config-file", str(REPO / "pyproject.toml"),
                          "--cache-dir", str(tmp_path), "--no-error-summary",
                          *(str(REPO / p) for p in ("onboard", "gateway", "replay"))],
                         capture_output=True, text=True, cwd=REPO, timeout=600)
    assert run.returncode == 0, f"mypy found errors:\n{run.stdout}{run.stderr}"
