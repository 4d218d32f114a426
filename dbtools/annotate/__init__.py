"""3-D annotation: the glove-posed hand model fitted to each depth frame (open3d ICP).

Modules: ``surface`` (the capsule model's surface: samples with normals,
analytic distance), ``init`` (initial wrist poses from the silhouette),
``fit`` (``HandFitter``: point cloud, point-to-plane ICP with a Tukey kernel,
forearm cut, scoring, tracking with a fallback to the initial search,
quality flags), ``quality`` (silhouette checks that catch flipped and
rotated fits), ``result`` (flags, ``FitParams``, ``FitResult``), ``refine`` (bounded finger-angle
refinement), ``render`` (model masks, keypoint projections), ``overlay``
(preview images), ``table`` (``annotations.parquet``), ``runner``
(``Annotator``, ``annotate_frames``, ``write_previews``), ``calibrate`` (the
subject's hand: digit lengths, radii and palm width from open-hand frames),
``truth`` (the end-to-end error against a simulation's ground truth, for reports),
``outliers`` (wrong fits found against the session's own fits: residual, coverage, jumps).

``annotations.parquet`` (one row per camera frame, in stream order; file
metadata key ``handdb.annotations`` holds JSON with ``schema_version``, the
fit parameters, the model scale, the segmenter and the library versions):

====================  =====  ==================================================================
column                type   meaning
====================  =====  ==================================================================
frame_index           int64  position of the frame in the camera stream (0-based)
frame_seq             int64  the camera's sequence number
frame_time_ns         int64  frame capture time, host monotonic clock
ok                    bool   True when no flag is set (the frame is usable ground truth)
flags                 int64  bit set of ``fit.FLAG_*``: 1 no_hand, 2 few_points, 4 high_residual,
                             8 low_coverage, 16 low_explained, 32 no_angles, 64 aligned_excluded,
                             128 implausible (model outside the silhouette: flipped/rotated fit),
                             256 outlier (a wrong fit by the session's standard: ``outliers``)
status                str    "ok" or the comma-separated flag names
w_rx, w_ry, w_rz      f64    wrist rotation (rotation vector, rad), hand frame -> camera
w_tx, w_ty, w_tz      f64    wrist joint position in the camera frame, mm
a_<dof>               f64    the 21 joint angles used (the glove's, refined if enabled), rad
c_<point>_<x|y|z>     f64    the 20 joint/fingertip positions in the camera frame, mm
d_<point>_<u|v>       f64    their projections into the depth image, px
i_<point>_<u|v>       f64    their projections into the color image, px
residual_mm           f64    RMS data-to-model distance of the hand points within 20 mm
coverage              f64    fraction of the visible model surface agreeing with the depth
explained             f64    fraction of the hand points within 10 mm of the model
explained_wide        f64    the same for all points ahead of the wrist within 330 mm (a fit on the
                             forearm leaves the forearm's far part unexplained)
outside               f64    fraction of the visible model surface over free space outside the
                             segmented silhouette (a reading behind it, or deep in a no-reading
                             area), among the surface the camera says anything about: a missing
                             reading beside readings (a lost fingertip) is unknown; at least 75 %
                             of the surface is counted (``quality``)
tip_out_mm            f64    largest distance (mm) of a model fingertip over free space from the
                             silhouette (and the unknown pixels touching it)
n_points              int64  depth points used for the fit (ahead of the wrist, near the hand)
init                  str    segmenter and initialisation of the chosen fit ("previous", "end0-palm+0", ...)
fit_ms                f64    wall time of the fit
mask_png              bytes  PNG of the model mask rendered at the fit ((H, W) uint8 part ids,
                             ``surface.MASK_PARTS``: 2 palm, 3..7 thumb..little); b"" if no fit
====================  =====  ==================================================================

NaN fills the pose and position columns of frames without a fit.  Builds keep
``table.usable(table)`` (rows with ``ok``) by default.
"""
