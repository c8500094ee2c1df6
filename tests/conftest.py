"""Fixtures shared by several test modules."""

import pytest


@pytest.fixture(scope="session")
def sim_recording(tmp_path_factory):
    """A noise-free simulated recording (pattern D, side, handheld, 6 s): ``(folder, rig, SimResult)``."""
    simulator = pytest.importorskip("springgraph.simulator")
    from springgraph.rig import load_rig

    rig = load_rig()
    res = simulator.simulate(rig, "D", 6.0, seed=3, orientation="side", handheld=1.0, mocap_noise=(0.0, 0.0))
    out = tmp_path_factory.mktemp("rec") / "rec_D"
    simulator.write_simulation(res, out)
    return out, rig, res


@pytest.fixture
def cheap_initialisation(monkeypatch):
    """The solver's initialisation search (slow with the exact model) replaced by one start: scale 1, base = camera."""
    import numpy as np  # lazy import: as the fixture above, nothing is imported at collection
    from springgraph.estimator import solver  # lazy import: likewise
    from springgraph.estimator.initialisation import InitialStart  # lazy import: likewise

    def cheap_start(model, camera_spline, t_samples, knots, config, check=None):
        """``check``: the cancellation hook, which a search this short does not need."""
        T = camera_spline.pose(np.clip(knots.control_times(), *camera_spline.valid_range()))
        return [InitialStart(scale=1.0, R_w_vo=np.eye(3), base_T=T)], {}

    monkeypatch.setattr(solver, "initial_candidates", cheap_start)
