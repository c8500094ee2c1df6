"""Spring-model (DFN) datasets, model and training (installed as ``springgraph.training``)."""
