"""What annotate knows of the depth sensor from the recording: its edge fattening.

Stereo block matching bleeds the nearer side of a depth edge about half its matching
window into the farther side: next to the hand's outline, pixels where the background is
read the hand's depth.  A model fitted to them grows by that band (a fingertip by 4 mm at
650 mm).  Knowing the band's width, the calibration and the fits give those pixels the
farther side's reading first (``fit.unfattened``; ``handdb annotate --edge-fatten-px``).
Time-of-flight and structured-light cameras (an SR305) have no such band.

The width is a property of the matcher, written by the capture daemon into the camera's
info (``SessionReader.camera_info``; strings):

- ``depth``: ``stereo`` for block-matched depth (other values: no fattening);
- ``stereo_fatten_px``: the band at the matching resolution (half the matching window:
  3 for a 7 x 7 census window);
- ``stereo_width``: the matching resolution's width (px), and ``stereo_fx`` its focal
  length (px) where the depth is registered to another camera (an OAK's color): the band
  is an angle, converted to the depth image's pixels by the focal lengths' ratio, or by
  the widths' where the matcher sees the depth image's field of view (the simulator).
"""

from __future__ import annotations


def edge_fatten_px(fatten_px: float, stereo_width: float, depth_width: float) -> float:
    """The band ``fatten_px`` wide at a matching resolution ``stereo_width`` px across, in
    pixels of a depth image ``depth_width`` px across (the same field of view)."""
    if not float(stereo_width) > 0 or not float(depth_width) > 0:
        raise ValueError(f"widths must be > 0, got {stereo_width} and {depth_width}")
    return float(fatten_px) * float(depth_width) / float(stereo_width)


def sensor_edge_fatten(
    info: dict[str, str], depth_width: int, depth_fx: float | None = None
) -> tuple[float, str]:
    """``(px of the depth image, what it rests on)`` from a camera's recorded ``info``, for a
    depth image ``depth_width`` px across with focal length ``depth_fx`` px.

    0 for a camera that does not say it is a stereo camera; a stereo camera whose info
    lacks the band's width raises ``ValueError`` naming the missing key (pass the width
    by hand then: ``handdb annotate --edge-fatten-px``)."""
    kind = str(info.get("depth", "")).strip().lower()
    if kind != "stereo":
        return 0.0, f"depth sensor {kind or 'not stated'}: no edge fattening"
    missing = [k for k in ("stereo_fatten_px", "stereo_width") if not info.get(k)]
    if missing:
        raise ValueError(f"camera info says stereo depth but lacks {', '.join(missing)}")
    try:
        fat, sw = float(info["stereo_fatten_px"]), float(info["stereo_width"])
    except ValueError:
        raise ValueError(
            f"camera info stereo_fatten_px {info['stereo_fatten_px']!r} / stereo_width "
            f"{info['stereo_width']!r}: not numbers"
        ) from None
    if not fat >= 0:
        raise ValueError(f"camera info stereo_fatten_px must be >= 0, got {fat:g}")
    sfx = info.get("stereo_fx")
    if sfx and depth_fx:
        try:
            px = edge_fatten_px(fat, float(sfx), depth_fx)
        except ValueError:
            raise ValueError(f"camera info stereo_fx {sfx!r}: not a number > 0") from None
        return px, f"stereo: {fat:g} px at focal length {sfx} px = {px:.2f} px of the depth"
    px = edge_fatten_px(fat, sw, depth_width)
    return px, f"stereo: {fat:g} px at {sw:g} px matching width = {px:.2f} px of the depth"
