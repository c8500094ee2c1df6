"""Synthetic video for tests, benchmarks and the demo: a textured scene rendered along a camera trajectory.

:mod:`springgraph.render.scene` builds the scene (textured planes);
:mod:`springgraph.render.video` renders frames and writes ``video.mp4`` with
``intrinsics.yaml``. Frames: world ``w`` gravity-aligned, z up; camera ``c``
the OpenCV optical frame; ``T_w_c`` maps camera coordinates into ``w``.
"""

from springgraph.render.scene import Scene, TexturedPlane, default_scene, procedural_texture
from springgraph.render.video import (
    FOURCCS,
    INTRINSICS_NAME,
    VIDEO_NAME,
    FrameRenderer,
    RenderedVideo,
    frame_times,
    interpolate_poses,
    render_frames,
    render_video,
    synthetic_camera_path,
)

__all__ = ["Scene", "TexturedPlane", "default_scene", "procedural_texture", "FOURCCS", "INTRINSICS_NAME",
           "VIDEO_NAME", "FrameRenderer", "RenderedVideo", "frame_times", "interpolate_poses", "render_frames",
           "render_video", "synthetic_camera_path"]
