# The `make demo` fly-through of skimage:motorcycle: a gentle swing a little beyond both inputs.
kind: swing
frames: 72
fps: 24
range: [-0.2, 1.2]
