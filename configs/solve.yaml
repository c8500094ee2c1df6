# springgraph solve: estimator settings (springgraph.estimator.SolveConfig; meaning and units of
# every option in docs/estimator.md). This file holds only what differs from the code defaults;
# today nothing does, so `--config configs/solve.yaml` solves exactly as no --config at all.
# Override an option by adding it here, for example (units: s, m, rad):
#   base_knot_spacing: 0.2        # s; default null: chosen from the spring's lowest mode
#   formulation: joint            # two_stage (default) | joint
#   physics_noise: deflection     # diagonal (default) | deflection
#   gravity_profile: true         # gravity sigma from the profile likelihood (extra LM solves)
