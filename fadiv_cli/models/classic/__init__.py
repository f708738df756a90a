"""The classical (non-learned) renderer: eq. (1) of the FaDIV-Syn paper, made robust.

Per target pixel and plane the warped inputs are compared; the planes where they agree best give
the colour. Not differentiable (cv2 box filters, inpainting); it has no parameters. One module per
step:

- `config`: `ClassicConfig`, every setting once, with its meaning and default;
- `planning`: the planes where the scene is, once per render (coarse sweeps between the inputs),
  from the checked scene points of `matching`;
- `bounds`: each pixel's allowed planes, from those points;
- `cost`: the windowed matching cost (on the views shrunk 2x) and each pixel's best plane;
- `colour`: the soft-argmin over the planes around each pixel's best one, blending the views,
  filling what no view sees;
- `threads`: plane chunks on worker threads;
- `renderer`: `ClassicRenderer`, the renderer of the interface, and `build`, the registry's factory.

What was tried, with its figures, and what each default was chosen on: docs/classic.md.
"""

from __future__ import annotations

from fadiv_cli.models.classic.config import ClassicConfig
from fadiv_cli.models.classic.renderer import ClassicRenderer, build

__all__ = ["ClassicConfig", "ClassicRenderer", "build"]
