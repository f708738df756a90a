"""render_views: depth plan and scene scale, batching, skipping, view checks."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from conftest import StandIn
from fadiv_cli.errors import BadOptionError, ModelError, SceneError
from fadiv_cli.render import choose_batch_size, plan_depth, render_views
from fadiv_cli.scenes import load_scene


def MeanOfPlanes(planes=4, views=None, depth_range=None):
    return StandIn(planes=planes, views=views, depth_range=depth_range, name="mean")


def test_plan_depth_sources(tiny_scene):
    sc = load_scene(tiny_scene)
    views = sc.views[:2]
    p = plan_depth(views, MeanOfPlanes(), scene_range=sc.depth_range)
    assert (p.plane_near, p.plane_far, p.scale) == (2.0, 20.0, 1.0)
    p = plan_depth(views, MeanOfPlanes(depth_range=(1.0, 100.0)), scene_range=sc.depth_range)
    assert p.scale == pytest.approx(0.5) and (p.plane_near, p.plane_far) == (1.0, 100.0)
    assert "rescaled by 0.5" in p.describe()
    p = plan_depth(views, MeanOfPlanes(depth_range=(1.0, 100.0)), near=3.0, far=9.0)
    assert (p.scale, p.plane_near, p.plane_far) == (1.0, 3.0, 9.0)
    with pytest.raises(SceneError, match=r"^--near/--far: near \(9\) must be less than far \(3\): give 0 < near < far$"):
        plan_depth(views, MeanOfPlanes(), near=9.0, far=3.0)
    with pytest.raises(SceneError, match="^--near/--far: near must be positive, got near=0: give 0 < near < far$"):
        plan_depth(views, MeanOfPlanes(), near=0.0, far=3.0)
    with pytest.raises(BadOptionError, match="give both --near and --far"):
        plan_depth(views, MeanOfPlanes(), near=1.0)


def test_render_views_batches_and_skips(tiny_scene):
    sc = load_scene(tiny_scene)
    views = [sc.views[0], sc.views[2]]
    targets = [sc.views[1].camera] * 5
    model = MeanOfPlanes()
    seen = []
    info = render_views(views, targets, model, scene_range=sc.depth_range, batch_size=2, skip={1},
                        on_frame=lambda i, rgb, m: seen.append((i, tuple(rgb.shape))))
    assert [i for i, _ in seen] == [0, 2, 3, 4]
    assert all(s == (3, 32, 48) for _, s in seen)
    assert model.batches == [2, 2]
    assert info.skipped == [1] and info.rendered == [0, 2, 3, 4]


def test_batching_gives_the_same_frames(tiny_scene):
    sc = load_scene(tiny_scene)
    views, targets = [sc.views[0], sc.views[2]], [sc.views[1].camera, sc.views[0].camera, sc.views[2].camera]
    out = {}
    for b in (1, 3):
        frames = []
        render_views(views, targets, MeanOfPlanes(), scene_range=sc.depth_range, batch_size=b,
                     on_frame=lambda i, rgb, m: frames.append(rgb))
        out[b] = torch.stack(frames)
    assert torch.allclose(out[1], out[3], atol=1e-6)


def test_view_checks(tiny_scene):
    sc = load_scene(tiny_scene)
    with pytest.raises(ModelError, match="takes exactly 3 input views, got 2"):
        render_views(sc.views[:2], [sc.views[1].camera], MeanOfPlanes(views=3), scene_range=(2, 20))
    with pytest.raises(SceneError, match=r"^views 'v0' and 'v0' are at the same position \(zero baseline\)"):
        render_views([sc.views[0], sc.views[0]], [sc.views[1].camera], MeanOfPlanes(), scene_range=(2, 20))
    with pytest.raises(BadOptionError, match="no frames"):
        render_views(sc.views[:2], [], MeanOfPlanes(), scene_range=(2, 20))


def test_choose_batch_size_refuses_with_scale():
    from fadiv_cli.errors import ResourceError

    m = MeanOfPlanes(planes=32)
    assert choose_batch_size(m, 64, 64, 2, 4, 10 * 2**30) == 4
    with pytest.raises(ResourceError, match=r"pass --scale 0\.\d\d"):
        choose_batch_size(m, 20000, 20000, 2, 1, 2 * 2**30)
    with pytest.raises(ResourceError, match=r"^rendering 20000x20000 with 32 planes needs about .* too little even "
                                            r"for --scale 0\.01: free memory or raise FADIV_MEMORY_LIMIT$"):
        choose_batch_size(m, 20000, 20000, 2, 1, 2**20)
