"""The typed API is checked: mypy over the four packages (settings in pyproject.toml)."""

from pathlib import Path

import mypy.api

ROOT = Path(__file__).resolve().parents[1]


def test_the_packages_type_check():
    packages = [str(ROOT / name) for name in ("sim", "frontend", "slam", "evaluation")]
    stdout, stderr, status = mypy.api.run(["--config-file", str(ROOT / "pyproject.toml"), *packages])
    assert status == 0, stdout + stderr
