# From s0 to s1 along the baseline and back, eased: a seamless loop (0 = view A, 1 = view B).
kind: swing
frames: 90
fps: 30
range: [-0.25, 1.25]
