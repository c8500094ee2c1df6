"""GTSAM factors of springgraph (installed as ``springgraph.factors``)."""
