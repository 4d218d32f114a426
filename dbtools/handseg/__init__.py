"""Depth-only whole-frame hand extraction of Xu et al. (2012), shared by sync, annotation and the recognizers.

Modules: ``median`` (4 x 4 median filter), ``templates`` (open-hand silhouettes
from the hand model), ``chamfer`` (detection, eqs. 1-2), ``tracking`` (Kalman,
eq. 3), ``regiongrow`` (eq. 4 and the wrist cut), ``colormap`` (mask onto the
color image), ``extractor`` (``HandExtractor``, ``HandMask``).
"""

from dbtools.handseg.colormap import ColorCalibration, map_mask_to_color
from dbtools.handseg.extractor import DETECTORS, HandExtractor, HandMask, HandSegError
from dbtools.handseg.median import median_filter, median_filter_even, median_filter_valid

__all__ = [
    "DETECTORS",
    "HandExtractor",
    "HandMask",
    "HandSegError",
    "ColorCalibration",
    "map_mask_to_color",
    "median_filter",
    "median_filter_even",
    "median_filter_valid",
]
