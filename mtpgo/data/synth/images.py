"""Background images of the synthetic recordings, drawn to scale from the road geometry.

Scales follow the datasets' conventions (as ``lxd-io`` applies them): a highD ``NN_highway.png`` has
0.1 m per pixel down-scaled by 4, i.e. :data:`HIGHD_METERS_PER_PIXEL` = 0.4 m per pixel, with pixel
``(u, v) = (x, y) / 0.4`` of the image-frame position; a rounD ``NN_background.png`` has
``orthoPxToMeter * image_scale`` m per pixel with pixel ``(u, v) = (xCenter, -yCenter) / that``.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
from PIL import Image, ImageDraw

from mtpgo.data.synth.highd_writer import HighwayGeometry
from mtpgo.data.synth.scenarios import RoundaboutScenario

__all__ = ["HIGHD_METERS_PER_PIXEL", "highway_image", "roundabout_image"]

HIGHD_METERS_PER_PIXEL: float = 0.4
_GRASS = (92, 122, 70)
_ASPHALT = (92, 92, 96)
_SHOULDER = (120, 120, 122)
_MARKING = (236, 236, 236)
_ISLAND = (104, 138, 80)
# highD-style dashes of the lane dividers [m]
_DASH, _GAP = 6.0, 12.0


def highway_image(geo: HighwayGeometry) -> Image.Image:
    """The highD background: two roads with solid edge lines and dashed lane dividers.

    An auxiliary lane is drawn only along its spans (``geo.aux_spans``); elsewhere the slow lane's
    outer marking is the road's edge line. The ramp roads are not drawn.
    """
    mpp = HIGHD_METERS_PER_PIXEL
    w, h = round(geo.length / mpp), round(geo.height / mpp)
    img = Image.new("RGB", (w, h), _GRASS)
    draw = ImageDraw.Draw(img)

    def dashed(v: int, x0: float, x1: float) -> None:
        x = x0
        while x < x1:
            draw.line((round(x / mpp), v, round(min(x + _DASH, x1) / mpp), v), fill=_MARKING, width=1)
            x += _DASH + _GAP

    for k, (marks, spans) in enumerate(
        zip((geo.upper_markings, geo.lower_markings), geo.aux_spans, strict=True)
    ):
        # the auxiliary lane is the outermost one: above the upper road, below the lower road
        aux, main = (marks[:2], marks[1:]) if k == 0 else (marks[-2:], marks[:-1])
        if not spans:
            main = marks
        top, bottom = main[0] / mpp, main[-1] / mpp
        draw.rectangle((0, top - 1.5 / mpp, w, top), fill=_SHOULDER)
        draw.rectangle((0, bottom, w, bottom + 1.5 / mpp), fill=_SHOULDER)
        draw.rectangle((0, top, w, bottom), fill=_ASPHALT)
        for x0, x1 in spans:
            draw.rectangle((x0 / mpp, aux[0] / mpp, x1 / mpp, aux[1] / mpp), fill=_ASPHALT)
            v = round((aux[0] if k == 0 else aux[1]) / mpp)
            draw.line((round(x0 / mpp), v, round(x1 / mpp), v), fill=_MARKING, width=1)
        for j, y in enumerate(main):
            v = round(y / mpp)
            if j in (0, len(main) - 1):
                edge = spans and ((k == 0 and j == 0) or (k == 1 and j == len(main) - 1))
                if not edge:
                    draw.line((0, v, w, v), fill=_MARKING, width=1)
                    continue
                # the slow lane's outer line: solid, dashed where the auxiliary lane runs beside it
                cuts = [0.0, *(x for span in spans for x in span), geo.length]
                for i in range(len(cuts) - 1):
                    if i % 2 == 1:
                        dashed(v, cuts[i], cuts[i + 1])
                    else:
                        draw.line(
                            (round(cuts[i] / mpp), v, round(cuts[i + 1] / mpp), v), fill=_MARKING, width=1
                        )
                continue
            dashed(v, 0.0, geo.length)
    return img


def _points(shape: str, h: float, mpp: float) -> np.ndarray:
    """(n, 2) pixel coordinates of a SUMO shape string ``"x,y x,y ..."`` (world metres)."""
    xy = np.array([[float(c) for c in pair.split(",")] for pair in shape.split()], dtype=float)
    points: np.ndarray = np.c_[(xy[:, 0] + h) / mpp, (h - xy[:, 1]) / mpp]
    return points


def _strip(points: np.ndarray, half_width: float) -> list[tuple[float, float]]:
    """Polygon of a polyline widened by ``half_width`` on both sides (vertex normals averaged)."""
    d = np.diff(points, axis=0)
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    t = np.vstack([d[:1], d[:-1] + d[1:], d[-1:]])
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)
    n = np.c_[-t[:, 1], t[:, 0]] * half_width
    ring = np.vstack([points + n, (points - n)[::-1]])
    return [(float(u), float(v)) for u, v in ring]


def roundabout_image(net_xml: str, scn: RoundaboutScenario) -> Image.Image:
    """The rounD background: every lane and junction of the SUMO network, to scale.

    The image covers the square recorded area of half-size ``scn.half_extent`` around the centre.
    """
    mpp = scn.ortho_px_to_meter * scn.image_scale
    h = scn.half_extent
    size = round(2.0 * h / mpp)
    img = Image.new("RGB", (size, size), _GRASS)
    draw = ImageDraw.Draw(img)
    root = ET.fromstring(net_xml)
    lanes = [
        (lane.get("shape", ""), float(lane.get("width", "3.2")), edge.get("function") == "internal")
        for edge in root.iter("edge")
        for lane in edge.iter("lane")
    ]
    edge_line = 0.15 / mpp
    for shape, width, internal in lanes:  # white edge lines: lanes drawn wider, covered below
        if not internal:
            draw.polygon(_strip(_points(shape, h, mpp), width / mpp / 2.0 + edge_line), fill=_MARKING)
    for shape, width, _ in lanes:
        draw.polygon(_strip(_points(shape, h, mpp), width / mpp / 2.0), fill=_ASPHALT)
    for junction in root.iter("junction"):
        if junction.get("type") != "internal" and junction.get("shape"):
            draw.polygon(
                [(float(u), float(v)) for u, v in _points(junction.get("shape", ""), h, mpp)], fill=_ASPHALT
            )
    inner = (scn.diameter / 2.0 - scn.ring_lane_width) / mpp
    c = h / mpp
    draw.ellipse(
        (c - inner - edge_line, c - inner - edge_line, c + inner + edge_line, c + inner + edge_line),
        fill=_MARKING,
    )
    draw.ellipse((c - inner, c - inner, c + inner, c + inner), fill=_ISLAND)
    return img
