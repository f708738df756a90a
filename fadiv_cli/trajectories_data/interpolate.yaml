# From input view A to view B (and on to C with three inputs): centres on straight lines,
# rotations by SLERP. The first frame is view A, the last the last input view.
kind: interpolate
frames: 60
fps: 30
