"""Packaging: every package is in pyproject.toml's list, the shipped configs load through springgraph.resources."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from springgraph.errors import ConfigError
from springgraph.resources import config_path, read_config_text
from springgraph.rig import DEFAULT_RIG_PATH, load_rig

ROOT = Path(__file__).resolve().parents[1]


def _setuptools() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["tool"]["setuptools"]


def test_every_package_is_listed():
    """A package missing from ``packages`` is left out of the wheel (an editable install still finds it)."""
    st = _setuptools()
    listed = set(st["packages"])
    source = {name: ROOT / d for name, d in st["package-dir"].items()}
    found = set()
    for name, directory in source.items():
        assert (directory / "__init__.py").is_file(), f"package-dir {name} = {directory} has no __init__.py"
        for init in directory.rglob("__init__.py"):
            found.add(".".join((name, *init.parent.relative_to(directory).parts)))
    assert found - listed == set(), "packages missing from pyproject.toml [tool.setuptools] packages"
    assert listed - found == set(), "listed packages without a source folder"


@pytest.mark.parametrize("name", sorted(p.name for p in (ROOT / "configs").glob("*.yaml")))
def test_shipped_configs_match_the_source(name):
    assert config_path(name).read_bytes() == (ROOT / "configs" / name).read_bytes()
    assert read_config_text(name) == (ROOT / "configs" / name).read_text(encoding="utf-8")


def test_default_rig_is_the_shipped_one():
    assert DEFAULT_RIG_PATH == config_path("rig.yaml")
    assert load_rig().fingerprint() == load_rig(ROOT / "configs" / "rig.yaml").fingerprint()


def test_missing_config_is_a_config_error():
    with pytest.raises(ConfigError, match="no_such.yaml"):
        config_path("no_such.yaml")
