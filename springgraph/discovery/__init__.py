"""Model-discrepancy workflow: grey-box rig model, residual analysis, effect naming.

Modules (import what you need; nothing heavy is imported here):

- :mod:`.data` recordings -> splines -> band-limited measured ``[f_c; alpha_c]``,
- :mod:`.greybox` parametrised rig on the simulator's physics, metric, forward simulation,
- :mod:`.identify` equation-error fits (LM, chord refits, block-sandwich covariance),
- :mod:`.effects` the effect library, :mod:`.gates` the acceptance gates,
- :mod:`.stats` Ljung-Box, block bootstrap, BIC, spectra, cross-correlation,
- :mod:`.diagnostics` residuals per axis / window / band, whiteness, signatures,
- :mod:`.workflow` ``discover(train, test, rig) -> DiscoveryResult``,
- :mod:`.report` ``write_report(result, out)`` (report.json, report.md, figures, rig.yaml).
"""
