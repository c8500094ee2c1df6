"""Configs shipped with the package: ``configs/*.yaml`` of the source tree, installed as ``springgraph.configs``.

pyproject.toml maps the top-level ``configs/`` folder onto the package
``springgraph.configs`` (setuptools ``package-dir``, YAML as package data), so
editable and wheel installs find the same files through :mod:`importlib.resources`.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from springgraph.errors import ConfigError

CONFIG_PACKAGE = "springgraph.configs"


def config_path(name: str) -> Path:
    """Filesystem path of the shipped config ``name`` (e.g. ``"rig.yaml"``); :class:`ConfigError` if absent."""
    ref = resources.files(CONFIG_PACKAGE).joinpath(name)
    if not isinstance(ref, Path) or not ref.is_file():
        raise ConfigError(f"shipped config {name!r} not found in {CONFIG_PACKAGE} (is springgraph installed?)")
    return ref


def read_config_text(name: str) -> str:
    """Text (UTF-8) of the shipped config ``name``."""
    return config_path(name).read_text(encoding="utf-8")
