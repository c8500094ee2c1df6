"""Model-discrepancy workflow: grey-box rig model, residual analysis, effect naming."""
