"""The packages' type hints hold: mypy, configured in ``pyproject.toml`` ([tool.mypy]), finds no error
in ``onboard``, ``gateway`` or ``replay``.  A hint that lies (an optional value used as if always set,
a detector called with arguments it does not take) fails here, not in a car."""
from __future__ import annotations

from pathlib import Path

from mypy import api

REPO = Path(__file__).resolve().parent.parent


def test_the_packages_type_check(tmp_path: Path) -> None:
    out, err, status = api.run(["--config-file", str(REPO / "pyproject.toml"), "--cache-dir", str(tmp_path),
                                "--no-error-summary", *(str(REPO / p) for p in ("onboard", "gateway", "replay"))])
    assert status == 0, f"mypy found errors:\n{out}{err}"
