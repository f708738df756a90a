# An explicit list of target cameras (fadiv convention: x ~ K (R X + t), R, t world-to-camera,
# OpenCV axes, metres for skimage:motorcycle, whose left camera is the world frame and whose
# right camera sits at x = 0.193). K, width and height default to input view A's.
# Here: the camera slides from the left to the right input and moves 0.1 m closer halfway.
kind: poses
fps: 10
poses:
  - {R: [[1, 0, 0], [0, 1, 0], [0, 0, 1]], t: [0.0, 0, 0]}
  - {R: [[1, 0, 0], [0, 1, 0], [0, 0, 1]], t: [-0.05, 0, -0.05]}
  - {R: [[1, 0, 0], [0, 1, 0], [0, 0, 1]], t: [-0.1, 0, -0.1]}
  - {R: [[1, 0, 0], [0, 1, 0], [0, 0, 1]], t: [-0.15, 0, -0.05]}
  - {R: [[1, 0, 0], [0, 1, 0], [0, 0, 1]], t: [-0.193, 0, 0.0]}
