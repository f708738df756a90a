# A loop around the mean input pose. radius in baseline units: [right, down] in the image plane
# and an optional third value along the viewing axis (one forward-and-back period per path).
# focus: the depth (world units) the cameras look at; leave it out to use the middle of the
# scene's depth range.
kind: spiral
frames: 90
fps: 30
radius: [0.5, 0.3, 0.2]
turns: 2
