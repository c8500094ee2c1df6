# springgraph solve: EXPERIMENTAL settings for broadband base motion (footfalls, hand tremor)
# with 30 Hz VO (docs/estimator.md, "Formulations", collocation). The default two-stage
# estimator differentiates the VO twice and holds the base to a band limit; on broadband
# bases both are biased. Here the camera spline is a variable at 3x the VO rate, tied to
# the VO by its noise model and to the base by the physics at every camera knot, and the
# base is a dense spline under a white-noise-on-jerk prior whose PSD is estimated per solve.
# About 10-30x slower than the default (minutes for 10 s on 2 cores). Units: s, Hz.
formulation: joint
camera_knot_spacing: 0.0111111   # s: 3 knots per 30 Hz VO frame interval
physics_sample_rate: 90.0        # Hz: one physics sample per camera knot
base_knot_spacing: 0.05          # s: dense base, regularised by the jerk prior, not by the knots
jerk_psd_trans: auto             # estimated per solve (E7b)
jerk_psd_rot: auto
reweight_rounds: 5
init_base_smoothing: 0.3         # s: LM starts' base low-passed (the VO-rate derivatives' error)
knot_systematic: false           # the dense base is not band-limited by its knots
