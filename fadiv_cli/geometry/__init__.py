"""Cameras, rotations and plane warps. The one camera convention of fadiv is stated here.

Convention:
    OpenCV axes: x right, y down, z forward (the camera looks along +z).
    A world point X (3,) projects to pixel x ~ K (R X + t), with R (3, 3), t (3,) mapping
    world to camera ("cam_from_world") and K (3, 3) in pixels of the image as stored.
    Pixel (0, 0) is the centre of the top-left pixel; the image spans [-0.5, W - 0.5] in x.
    The camera centre is C = -R^T t.

Every loader converts its source format to this convention at load time (see `fadiv_cli.scenes`);
nothing downstream ever sees another convention. Geometry is computed in float64.

Modules: `camera` (the pinhole `Camera`), `rotations` (slerp, mean rotation, look-at, axis-angle;
scipy's `Rotation`), `warp` (plane-induced homographies and the one `grid_sample` helper).
"""

from fadiv_cli.geometry.camera import Camera, stack_cameras

__all__ = ["Camera", "stack_cameras"]
