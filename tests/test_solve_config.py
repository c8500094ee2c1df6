"""SolveConfig: Enum options from strings, plain data out, and configs/solve.yaml kept minimal and in step."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from springgraph.config import read_yaml_mapping
from springgraph.errors import ConfigError
from springgraph.estimator import (
    Backend,
    FactorGrouping,
    Formulation,
    PhysicsNoise,
    SolveConfig,
    SolveResult,
)
from springgraph.trajectory import Trajectory

SOLVE_YAML = Path(__file__).resolve().parents[1] / "configs" / "solve.yaml"


def test_solve_yaml_holds_only_non_defaults():
    raw = read_yaml_mapping(SOLVE_YAML, "solve")
    fields = {f.name for f in dataclasses.fields(SolveConfig)}
    default = SolveConfig().to_dict()
    assert set(raw) <= fields, sorted(set(raw) - fields)
    same = sorted(k for k, v in raw.items() if SolveConfig.from_dict({k: v}).to_dict()[k] == default[k])
    assert not same, f"configs/solve.yaml repeats code defaults: {same}"


def test_solve_yaml_gives_the_cli_default():
    """``springgraph solve`` / ``bench`` without --config use ``SolveConfig()``: the shipped file must agree."""
    assert SolveConfig.from_yaml(SOLVE_YAML) == SolveConfig()


def test_string_options_become_enums():
    cfg = SolveConfig.from_dict(dict(formulation="joint", backend="gtsam", physics_noise="deflection",
                                     factor_grouping="run"))
    assert cfg.formulation is Formulation.JOINT and cfg.backend is Backend.GTSAM
    assert cfg.physics_noise is PhysicsNoise.DEFLECTION and cfg.factor_grouping is FactorGrouping.RUN
    assert SolveConfig(formulation="joint").formulation is Formulation.JOINT  # the constructor too
    assert SolveConfig().formulation == "two_stage"  # an Enum member equals its YAML string


@pytest.mark.parametrize("bad", [dict(formulation="three_stage"), dict(backend="ceres"), dict(physics_noise="full"),
                                 dict(factor_grouping="segment"), dict(camera_smoothing="manual"),
                                 dict(no_such_option=1), dict(order="six"), dict(reweight=1)])
def test_bad_options_raise_config_error(bad):
    with pytest.raises(ConfigError):
        SolveConfig.from_dict(bad)


def test_camera_smoothing_number_auto_or_null():
    assert SolveConfig.from_dict({"camera_smoothing": "auto"}).camera_smoothing == "auto"
    assert SolveConfig.from_dict({"camera_smoothing": 0.5}).camera_smoothing == 0.5
    assert SolveConfig.from_dict({"camera_smoothing": None}).camera_smoothing is None


def test_bad_yaml_names_the_file(tmp_path):
    p = tmp_path / "solve.yaml"
    p.write_text("formulation: nope\n")
    with pytest.raises(ConfigError, match="solve.yaml"):
        SolveConfig.from_yaml(p)


def test_to_dict_is_plain_data_and_round_trips():
    cfg = SolveConfig(formulation="joint", physics_noise="deflection", camera_smoothing=2.0, base_knot_spacing=0.2)
    d = cfg.to_dict()
    assert d["formulation"] == "joint" and type(d["formulation"]) is str
    assert all(type(d[k]) is str for k in ("backend", "physics_noise", "factor_grouping"))
    text = yaml.safe_dump(d)  # safe_dump refuses Enum members
    assert SolveConfig.from_dict(yaml.safe_load(text)) == cfg


def test_result_json_writes_plain_strings():
    traj = Trajectory(np.array([0.0, 1.0]), np.stack([np.eye(4)] * 2))
    res = SolveResult(base=traj, camera=traj, scale=1.0, scale_sigma=0.1, R_w_vo=np.eye(3),
                      gravity_vo=np.array([0.0, 0.0, -1.0]), gravity_sigma_deg=1.0, cost=0.0, iterations=1,
                      converged=True, warnings=[], knot_spacing=0.2, camera_knot_spacing=0.03,
                      formulation=SolveConfig().formulation)
    d = json.loads(json.dumps(res.to_dict()))
    assert d["formulation"] == "two_stage" and type(res.to_dict()["formulation"]) is str
