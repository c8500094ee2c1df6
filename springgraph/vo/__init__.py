"""Monocular VO front end: video -> camera poses ``T_w_c`` (arbitrary scale) with container timestamps.

Three back ends behind one call, :func:`run_vo` (:mod:`springgraph.vo.frontend`):

- ``colmap`` (:mod:`springgraph.vo.colmap`): pycolmap SIFT extraction with the
  given intrinsics (one camera, fixed), sequential matching, incremental
  mapping; the largest model is the trajectory, the others are ``segments``.
  Every pycolmap call of springgraph lives in that module and in
  :mod:`springgraph.vo.window_ba`.
- ``klt`` (:mod:`springgraph.vo.klt`): OpenCV corners tracked with pyramidal
  Lucas-Kanade, essential-matrix initialisation, PnP against triangulated
  landmarks, periodic re-triangulation and a final pose/structure
  alternation. Fast, less accurate.
- ``klt_ba`` (:mod:`springgraph.vo.klt_ba`): the same tracks with keyframes,
  a sliding-window bundle adjustment (pycolmap / Ceres,
  :mod:`springgraph.vo.window_ba`), a final bundle adjustment of the
  keyframes and a motion-only refinement of the other frames; optionally a rolling-shutter correction, with the readout time
  given or estimated (:mod:`springgraph.vo.rolling_shutter`); after a lost track a new model (like
  COLMAP's models: the longest is the trajectory, the others ``segments``). Per-frame
  track counts and reprojection errors in ``info`` (also for ``klt`` and
  ``colmap``).

Frames: ``w`` is the VO's own world (for ``klt`` and ``klt_ba`` the first registered camera;
for ``colmap`` COLMAP's), scale arbitrary; ``c`` is the OpenCV optical camera
frame (x right, y down, z forward); ``T_w_c`` maps camera coordinates into
``w``. Times are the container's, in seconds (:mod:`springgraph.vo.video`).

Results are cached under ``cache_dir`` by the SHA-256 of the video bytes and
the settings (:mod:`springgraph.vo.cache`), so a rerun skips VO.
"""

from springgraph.vo.cache import DEFAULT_CACHE_DIR
from springgraph.vo.colmap import ColmapOptions
from springgraph.vo.frontend import check_vo_inputs, run_vo
from springgraph.vo.klt import KLTOptions
from springgraph.vo.klt_ba import KLTBAOptions
from springgraph.vo.result import CACHE_VERSION, VOMethod, VOResult

__all__ = ["run_vo", "check_vo_inputs", "VOMethod", "VOResult", "ColmapOptions", "KLTOptions", "KLTBAOptions", "CACHE_VERSION", "DEFAULT_CACHE_DIR"]
