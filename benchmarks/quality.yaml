# The fadiv quality benchmark: held-out real views of every scene in ../shared/data.
#
# `fadiv bench quality` renders each target view at its own camera from the task's input views and
# compares it with the real photo (PSNR on [0, 1], SSIM as scikit-image's Gaussian SSIM; see
# fadiv_cli/metrics.py). The README's quality table is generated from this file by that command.
#
# Fields:
#   data: folder holding the scenes, relative to this file (overridden by --data).
#   crop: border in pixels excluded from every metric.
#   scenes.<key>.path: the scene's pose file or folder, relative to `data` (loaded by
#     fadiv_cli.scenes.load_scene, which autodetects the format).
#   scenes.<key>.depth_range: [near, far] in scene units, used exactly like a depth range stored in
#     the scene file (a learned model rescales the world so that near maps to its own near; the
#     classic renderer sweeps [near, far]). Values are the ones each scene's README suggests.
#   scenes.<key>.tasks: inputs (view names), targets (held-out view names), kind: interpolation
#     (the target lies between the inputs along their baseline) or extrapolation (beyond them).
#     The kind is checked against the cameras when the benchmark runs.
#
# Not included: stereo_middeval3_motorcycle. It has only two views (im0, im1), so no real photo is
# left to hold out: a target task would need a view synthesised from the ground-truth disparity,
# which would measure that warp as much as the model. It stays a render demo, not a benchmark task.
version: 1
data: ../../shared/data
crop: 0

scenes:
  middlebury_temple_ring:
    # Ring of views 13-31, 7.66 deg and 0.075 units between neighbours; object at 0.50-0.65.
    path: middlebury_temple_ring/cameras.txt
    depth_range: [0.48, 0.67]
    tasks:
      - {inputs: [templeR0013, templeR0015], targets: [templeR0014], kind: interpolation}
      - {inputs: [templeR0017, templeR0019], targets: [templeR0018], kind: interpolation}
      - {inputs: [templeR0021, templeR0023], targets: [templeR0022], kind: interpolation}
      - {inputs: [templeR0025, templeR0027], targets: [templeR0026], kind: interpolation}
      - {inputs: [templeR0013, templeR0014], targets: [templeR0015], kind: extrapolation}
      - {inputs: [templeR0020, templeR0021], targets: [templeR0019], kind: extrapolation}
      - {inputs: [templeR0024, templeR0025], targets: [templeR0026], kind: extrapolation}
      - {inputs: [templeR0028, templeR0029], targets: [templeR0030], kind: extrapolation}
      - {inputs: [templeR0016, templeR0018, templeR0020], targets: [templeR0017, templeR0019], kind: interpolation}
      - {inputs: [templeR0022, templeR0023, templeR0024], targets: [templeR0025], kind: extrapolation}

  llff_fern:
    # Handheld grid (rows 0-4, 5-9, 10-15, 16-19), neighbours about 1.1 units apart, depth 17-80.
    path: llff_fern/poses_bounds.npy
    depth_range: [16.0, 100.0]
    tasks:
      - {inputs: [image000, image002], targets: [image001], kind: interpolation}
      - {inputs: [image001, image003], targets: [image002], kind: interpolation}
      - {inputs: [image006, image008], targets: [image007], kind: interpolation}
      - {inputs: [image011, image013], targets: [image012], kind: interpolation}
      - {inputs: [image000, image001], targets: [image002], kind: extrapolation}
      - {inputs: [image002, image003], targets: [image004], kind: extrapolation}
      - {inputs: [image007, image008], targets: [image009], kind: extrapolation}
      - {inputs: [image012, image013], targets: [image014], kind: extrapolation}
      - {inputs: [image000, image002, image004], targets: [image001, image003], kind: interpolation}
      - {inputs: [image011, image012, image013], targets: [image014], kind: extrapolation}

  middlebury2003_cones:
    # Rectified, equal steps along x; only three views, so no 3-view task leaves a target.
    path: middlebury2003_cones/cameras_pseudo.txt
    depth_range: [30.0, 400.0]
    tasks:
      - {inputs: [im2, im6], targets: [im4], kind: interpolation}
      - {inputs: [im2, im4], targets: [im6], kind: extrapolation}
      - {inputs: [im4, im6], targets: [im2], kind: extrapolation}

  tsukuba_row3:
    # Rectified row of 5 equally spaced views (col1..col5), 5-14 px disparity per step.
    path: tsukuba_row3/cameras_pseudo.txt
    depth_range: [25.0, 100.0]
    tasks:
      - {inputs: [scene1.row3.col1, scene1.row3.col3], targets: [scene1.row3.col2], kind: interpolation}
      - {inputs: [scene1.row3.col2, scene1.row3.col4], targets: [scene1.row3.col3], kind: interpolation}
      - {inputs: [scene1.row3.col3, scene1.row3.col5], targets: [scene1.row3.col4], kind: interpolation}
      - {inputs: [scene1.row3.col1, scene1.row3.col5], targets: [scene1.row3.col2, scene1.row3.col3, scene1.row3.col4], kind: interpolation}
      - {inputs: [scene1.row3.col1, scene1.row3.col2], targets: [scene1.row3.col3], kind: extrapolation}
      - {inputs: [scene1.row3.col4, scene1.row3.col5], targets: [scene1.row3.col3], kind: extrapolation}
      - {inputs: [scene1.row3.col2, scene1.row3.col3], targets: [scene1.row3.col4], kind: extrapolation}
      - {inputs: [scene1.row3.col1, scene1.row3.col3, scene1.row3.col5], targets: [scene1.row3.col2, scene1.row3.col4], kind: interpolation}
      - {inputs: [scene1.row3.col1, scene1.row3.col2, scene1.row3.col3], targets: [scene1.row3.col4], kind: extrapolation}
      - {inputs: [scene1.row3.col3, scene1.row3.col4, scene1.row3.col5], targets: [scene1.row3.col2], kind: extrapolation}

skipped:
  stereo_middeval3_motorcycle: "two views only (im0, im1): no held-out photo to compare with"
