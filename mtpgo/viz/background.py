"""Background images of recordings for the viewer: where they lie, and cropped copies for examples.

highD and rounD put pixel ``(u, v)`` of a background image at image-frame position
``(u, v) * meters_per_pixel``, and the readers' world frame (:mod:`mtpgo.data.readers`) is that frame
with ``y -> -y``, so an image of ``W x H`` pixels spans ``[0, W m] x [-H m, 0]`` of the world frame.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Final

from PIL import Image

from mtpgo.data.readers import Recording, reader_for

__all__ = [
    "IMAGE_MARGIN",
    "IMAGE_METERS_PER_PIXEL",
    "background_extent",
    "crop_background",
    "meters_per_pixel",
]

IMAGE_MARGIN: Final[float] = 30.0  # [m] of background kept around the scene
IMAGE_METERS_PER_PIXEL: Final[float] = 0.25  # at least this coarse after down-scaling
_ROUND = 2  # decimals of the extent [m]


def meters_per_pixel(recording: Recording, manifest: dict[str, Any]) -> float:
    """Scale of the recording's background image: the generator's, else its reader's convention.

    See :meth:`mtpgo.data.readers.RecordingReader.meters_per_pixel`.
    """
    site = manifest.get("site", {})
    if "imageMetersPerPixel" in site:
        return float(site["imageMetersPerPixel"])
    return reader_for(recording.dataset).meters_per_pixel(recording)


def background_extent(width_px: int, height_px: int, meters_per_pixel: float) -> tuple[float, ...]:
    """World extent ``(xmin, xmax, ymin, ymax)`` of a highD/rounD background image of ``W x H`` pixels.

    Both datasets put pixel ``(u, v)`` at image-frame position ``(u, v) * meters_per_pixel``; the readers'
    world frame is that with ``y -> -y``, so the image spans ``[0, W m] x [-H m, 0]``.
    """
    return 0.0, width_px * meters_per_pixel, -height_px * meters_per_pixel, 0.0


def crop_background(
    recording: Recording, scene: dict[str, Any], mpp: float, out: Path
) -> dict[str, Any] | None:
    """Crop the recording's background to the scene (plus a margin), down-scale it, write it to ``out``.

    Args:
        recording: the recording (its ``background`` image; ``None`` gives ``None``).
        scene: the example scene (histories and ``viewer.ground_truth`` set the crop).
        mpp: metres per pixel of the image (:func:`meters_per_pixel`).
        out: PNG to write.

    Returns:
        The ``viewer.background`` entry: ``{"image": out.name, "extent": [xmin, xmax, ymin, ymax]}``.
    """
    if recording.background is None:
        return None
    with Image.open(recording.background) as source:
        image = source.convert("RGB")
    x0, x1, y0, y1 = background_extent(image.width, image.height, float(mpp))
    pts = [(s["x"], s["y"]) for a in scene["agents"] for s in a["history"]]
    pts += [(r[1], r[2]) for g in scene["viewer"]["ground_truth"] for r in g["future"]]
    xs, ys = [p[0] for p in pts], [p[1] for p in pts]
    lo_x, hi_x = max(x0, min(xs) - IMAGE_MARGIN), min(x1, max(xs) + IMAGE_MARGIN)
    lo_y, hi_y = max(y0, min(ys) - IMAGE_MARGIN), min(y1, max(ys) + IMAGE_MARGIN)
    # pixel box: u = x / mpp, v = -y / mpp (see background_extent)
    box = (
        math.floor(lo_x / mpp),
        math.floor(-hi_y / mpp),
        math.ceil(hi_x / mpp),
        math.ceil(-lo_y / mpp),
    )
    crop = image.crop(box)
    scale = max(1.0, IMAGE_METERS_PER_PIXEL / float(mpp))
    size = (max(1, round(crop.width / scale)), max(1, round(crop.height / scale)))
    crop.resize(size, Image.Resampling.LANCZOS).quantize(colors=32).save(out, optimize=True)
    extent = [box[0] * mpp, box[2] * mpp, -box[3] * mpp, -box[1] * mpp]
    return {"image": out.name, "extent": [round(v, _ROUND) for v in extent]}
