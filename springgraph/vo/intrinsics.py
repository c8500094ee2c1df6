"""Camera intrinsics for VO: load and check against the video size, rescale, serialise for the cache key."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

from springgraph.errors import FormatError, VOError
from springgraph.formats import CameraIntrinsics, read_intrinsics


def load_intrinsics(intrinsics: CameraIntrinsics | str | os.PathLike | None, width: int, height: int) -> CameraIntrinsics:
    """Intrinsics of ``width x height`` [px] images from an object or a file ``read_intrinsics`` reads.

    Missing ``width``/``height`` are filled in; :class:`VOError` when none are
    given, the file is missing or unreadable, or the size does not match.
    """
    if intrinsics is None:
        raise VOError("camera intrinsics are required for VO (none given)")
    source = "intrinsics"
    if not isinstance(intrinsics, CameraIntrinsics):
        source = str(intrinsics)
        path = Path(intrinsics)
        if not path.is_file():
            raise VOError(f"{path}: intrinsics file not found")
        try:
            intrinsics = read_intrinsics(path)
        except (FormatError, ValueError) as exc:
            raise VOError(f"cannot read intrinsics: {exc}") from exc
    if intrinsics.width is None or intrinsics.height is None:
        return dataclasses.replace(intrinsics, width=width, height=height)
    if (intrinsics.width, intrinsics.height) != (width, height):
        raise VOError(
            f"{source}: intrinsics are for {intrinsics.width}x{intrinsics.height} images but the video is {width}x{height}"
        )
    return intrinsics


def intrinsics_dict(intr: CameraIntrinsics) -> dict:
    """JSON-ready dict of the intrinsics (pixels)."""
    return {"fx": intr.fx, "fy": intr.fy, "cx": intr.cx, "cy": intr.cy, "dist": [float(d) for d in intr.dist],
            "width": intr.width, "height": intr.height}


def scale_intrinsics(intr: CameraIntrinsics, width: int, height: int) -> CameraIntrinsics:
    """Intrinsics for the image resized from ``intr.width x intr.height`` to ``width x height`` [px].

    Pixel centres stay consistent: ``c' = (c + 0.5) s - 0.5``. Distortion is unchanged.
    """
    if intr.width is None or intr.height is None:
        raise ValueError("intrinsics need width and height to be rescaled")
    if (width, height) == (intr.width, intr.height):
        return intr
    sx, sy = width / intr.width, height / intr.height
    return dataclasses.replace(
        intr,
        fx=intr.fx * sx,
        fy=intr.fy * sy,
        cx=(intr.cx + 0.5) * sx - 0.5,
        cy=(intr.cy + 0.5) * sy - 0.5,
        width=width,
        height=height,
    )
