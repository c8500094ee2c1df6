"""The one recording-folder loader (:mod:`springgraph.recording`), as training and discovery use it."""

from __future__ import annotations

import numpy as np
import pytest

from springgraph.discovery.data import KinematicsConfig, load_kinematics, prepare_recording
from springgraph.recording import Recording, RecordingError, load_recording


def test_load_simulated_recording(sim_recording):
    path, rig, res = sim_recording
    rec = load_recording(path)
    assert isinstance(rec, Recording) and rec.name == "rec_D" and rec.path == str(path)
    assert rec.rig_fingerprint == rig.fingerprint() and rec.info["pattern"] == "D"
    assert len(rec.base) == len(res.base) and len(rec.camera) == len(res.camera)
    assert {"t", "f_c", "alpha_c", "T_w_b", "T_w_c"} <= set(rec.truth_arrays)
    assert load_recording(path, name="other").name == "other"


def test_missing_pose_files_fail_clearly(tmp_path):
    with pytest.raises(RecordingError, match="not a recording folder"):
        load_recording(tmp_path / "absent")
    (tmp_path / "base.tum").write_text("")
    with pytest.raises(RecordingError, match="needs base.tum"):
        load_recording(tmp_path)


def test_discovery_kinematics_from_the_shared_loader(sim_recording):
    path, rig, _ = sim_recording
    cfg = KinematicsConfig()
    kin = load_kinematics(path, rig.g_w, cfg)
    rec = load_recording(path)
    ref = prepare_recording(rec.base, rec.camera, rig.g_w, cfg, name=str(path))
    assert kin.name == str(path)
    np.testing.assert_array_equal(kin.t, ref.t)
    np.testing.assert_array_equal(kin.measured_at(0.0), ref.measured_at(0.0))
