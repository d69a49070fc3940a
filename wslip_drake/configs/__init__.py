"""Shipped configuration files (package data), loaded with ``--config``."""

from pathlib import Path

#: The folder of the shipped YAML files.
CONFIG_DIR = Path(__file__).resolve().parent


def config_file(name: str) -> Path:
    """The shipped config file ``name`` (e.g. ``"paper.yaml"``)."""
    path = CONFIG_DIR / name
    if not path.is_file():
        raise FileNotFoundError(f"no shipped config {name!r} in {CONFIG_DIR}")
    return path
