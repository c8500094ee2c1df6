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
