"""Synthetic video for tests, benchmarks and the demo: a textured scene rendered along a camera trajectory.

:mod:`springgraph.render.scene` builds the scene (textured planes, rich or poor
texture); :mod:`springgraph.render.video` renders frames and writes ``video.mp4``
with ``intrinsics.yaml`` and ``render.json``; :mod:`springgraph.render.settings`
holds the camera's exposure, rolling-shutter readout and sensor noise
(:mod:`springgraph.render.sensor`), integrated by :mod:`springgraph.render.exposure`.
Frames: world ``w`` gravity-aligned, z up; camera ``c`` the OpenCV optical frame;
``T_w_c`` maps camera coordinates into ``w``.
"""

from springgraph.render.poses import interpolate_poses
from springgraph.render.scene import Scene, SceneKind, TexturedPlane, default_scene, poor_texture, procedural_texture
from springgraph.render.sensor import SensorNoise
from springgraph.render.settings import RenderSettings
from springgraph.render.video import (
    FOURCCS,
    INTRINSICS_NAME,
    RENDER_INFO_NAME,
    VIDEO_NAME,
    FrameRenderer,
    RenderedVideo,
    frame_times,
    read_render_info,
    render_frames,
    render_video,
    synthetic_camera_path,
)

__all__ = ["Scene", "SceneKind", "TexturedPlane", "default_scene", "poor_texture", "procedural_texture",
           "SensorNoise", "RenderSettings", "FOURCCS", "INTRINSICS_NAME", "RENDER_INFO_NAME", "VIDEO_NAME",
           "FrameRenderer", "RenderedVideo", "frame_times", "interpolate_poses", "read_render_info", "render_frames", "render_video",
           "synthetic_camera_path"]
