"""Evaluation on held-out views and the benchmarks built on it (library side of `fadiv eval` and
`fadiv bench`). Nothing here prints; everything returns plain data (dataclasses with `to_dict()`).

    cameras.py     how a target camera relates to the inputs: nearest input, interpolation or extrapolation
    targets.py     render target views at their own cameras and score them (PSNR, SSIM, LPIPS)
    definition.py  the quality benchmark's definition file (benchmarks/quality.yaml): scenes, ranges, tasks
    runner.py      run every task of a definition for each renderer, at the benchmark's and a loosened range
    report.py      aggregate the runs (groups, means over scenes) and write them as JSON or Markdown
    stability.py   temporal stability of a rendered trajectory: frame-to-frame change per segment
    job.py         `fadiv eval` as a job: checked before a model loads (`prepare_*`), then run (`run_*`)
"""
