# Along the baseline A -> B and beyond it. range is in baseline units: 0 = view A, 1 = view B.
kind: extrapolate
frames: 60
fps: 30
range: [-0.5, 1.5]
