"""The installed package's version, for `--version` and the files the program writes."""

from importlib.metadata import PackageNotFoundError, version


def package_version() -> str:
    """acoustic-slam's version as installed, or 'unknown' when run from a bare source tree."""
    try:
        return version("acoustic-slam")
    except PackageNotFoundError:
        return "unknown (not installed)"
