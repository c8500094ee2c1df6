"""Solve settings shared by the test modules (constants, so a plain module rather than conftest fixtures)."""

#: a short initialisation search: 8 gravity candidates, 7 scales, one start refined for 3 iterations
QUICK_SEARCH = dict(gravity_candidates=8, scale_grid=7, n_starts=1, start_iterations=3)

#: the post-solve re-solves off: the knot-spacing and smoothing systematic terms and the consistency checks
NO_POST_SOLVE = dict(knot_systematic=False, smoothing_systematic=False, consistency_check=False)
