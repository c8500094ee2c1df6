# springgraph solve: estimator settings (springgraph.estimator.SolveConfig). Units: s, m, rad.
formulation: two_stage        # two_stage (seed: camera spline fitted to VO, then physics) | joint
order: 6                      # base spline order: 6 quintic (default), 4 cubic. Measured (damped default rig, exact
                              # damped model, 10 s pattern C, seeds 1-3, 0.198 s knots, noise-free VO): cubic err_s
                              # -3.5..-5.8 %, err_G 0.8-2.1 deg; quintic +0.2..+1.7 %, 0.24-0.40 deg. A cubic base
                              # misfits the true base by ~0.1 mm, which this rig turns into ~0.4 rad/s^2 of
                              # systematic angular residual, and the angular rows carry the scale.
camera_order: 4               # camera spline order (VO fit)
base_knot_spacing: null       # s; null: chosen from the spring's lowest mode (base_knot_factor / f_min)
base_knot_factor: 0.30           # f_min at the upright equilibrium (1.514 Hz default rig) -> 0.198 s; measured: 0.1 s knots -> err_s 5-8 %, 0.15 s -> 1.2 %, 0.2 s -> 0.03-0.4 %, 0.3 s -> gravity 1.8-3.9 deg (smooth base, noise-free VO); 10 s: 0.236 s -> gravity 18-24 deg
base_knot_factor_noisy: 0.45  # used instead when GCV finds VO noise (camera spline smoothed): 0.297 s on the default rig.
                              # measured (quintic, 3 seeds): 3 % VO noise err_s 0.198 s -32..-50 %, 0.25 s -5.5..-9.8 %,
                              # 0.3 s -1.1..-5.2 %; 5 % -1.9..-5.6 %; 10 % -2.2..-7.3 % (gravity 2.6-20 deg: not solved)
knot_systematic: true         # re-solve at knot_systematic_ratio x the knot spacing (warm start) and add the change of
knot_systematic_ratio: 1.25   # scale and gravity to their sigmas in quadrature (the spacing is a modelling choice)
gravity_profile: false        # gravity sigma = max(marginal, profile likelihood): gravity held at +-2 sigma along both
                              # tilt directions, base and scale re-solved (5+ extra LM solves, ~10-25 s per 10 s). Under
                              # VO noise the cost is flat in gravity and the Hessian can understate it (docs/BENCH.md)
gravity_profile_iterations: 30
camera_knot_spacing: null     # s, camera spline; null: the VO frame interval (resolves ringing up to ~VO rate/4)
camera_smoothing: auto        # camera-spline acceleration penalty lambda (rot. and pos. alike); auto: GCV on the VO
                              # (choose_camera_smoothing; lambda <= 1e-3 -> plain interpolating fit); null: off.
                              # measured (10 s, pattern C, undamped, smooth base, own init): 3 % VO noise err_s
                              # -93..-99 % without -> -9.5 % (seed 3), +/-, 10 %: -14 %; gravity 3.7-14 deg; the
                              # reported sigmas do NOT cover these errors yet (see report).
camera_smoothing_factor: 1.0  # multiplies lambda; 10 flips the scale bias (+5.6..+7.6 % at 3 %) and worsens gravity
camera_smoothing_per_channel: true  # auto: GCV's own lambda for rotations and for positions. measured (3 % VO noise on
                              # one channel only, 2 seeds): one shared lambda -> rotation-only noise err_G 111-117 deg,
                              # translation-only noise scale collapse (-98 %); per channel -> err_s 0.1-1.9 %, err_G
                              # 2.0-5.9 deg; equal noise on both: unchanged (3 seeds, 3 and 10 %); from COLMAP video
                              # (5 clips) err_s 0.05-0.10 instead of 0.07-0.21
huber_k: 1.345                # VO Huber threshold (whitened units); null = plain Gaussian
vo_sigma_rot: null            # rad; null: estimated from the VO fit (median absolute residual)
vo_sigma_trans: null          # VO units; null: estimated
physics_huber_k: 1.345          # Huber on each physics sample (whitened units); null = Gaussian
physics_sigma_lin: 0.3        # m/s^2, initial (re-estimated when reweight)
physics_sigma_ang: 3.0        # rad/s^2, initial
physics_noise: diagonal       # diagonal | deflection (Sigma_i = J_i Sigma_D J_i^T + diag(sl^2, sa^2), per sample)
deflection_sigma_rot: 0.001   # rad, Sigma_D rotation (physics_noise: deflection)
deflection_sigma_trans: 0.0002  # m, Sigma_D translation
reweight: true
correlation_inflation: true
jerk_psd_trans: null          # m^2/s^5: white-noise-on-jerk base prior (off)
jerk_psd_rot: null            # rad^2/s^5
scale_prior: null             # m per VO unit (off)
scale_prior_sigma_rel: 0.01
yaw_sigma: 0.001              # rad, yaw gauge prior on R_w_vo
scale_min: 0.001              # scale search range, m per VO unit
scale_max: 1000.0
scale_grid: 13
n_starts: 2
start_iterations: 6
gravity_candidates: 24
init_rate_hz: 10.0
max_iterations: 100
backend: python               # python LM loop (fast) | gtsam C++ LevenbergMarquardtOptimizer
factor_grouping: sample       # sample: one physics factor per sample (per-sample Huber) | run: per segment
edge_trim: 0.1                # s trimmed at both ends
