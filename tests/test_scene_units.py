"""A RealEstate10k scene is in the dataset's units: training and evaluation put the planes at the same depths."""

from __future__ import annotations

import json

import pytest
import torch
from click.testing import CliRunner

from conftest import StandIn
from fadiv_cli.cli import cli
from fadiv_cli.data import RealEstate10k
from fadiv_cli.evaluation.targets import evaluate_views
from fadiv_cli.render import plan_depth
from fadiv_cli.scenes import load_scene
from fadiv_cli.train import psv_batch
from tests.test_presets import write_re10k


class Probe(StandIn):
    """The stand-in renderer, keeping the plane sweep volumes it is given and returning the first plane."""

    def __init__(self, num_planes, depth_range):
        super().__init__(planes=num_planes, views=2, depth_range=depth_range, name="probe")
        self.volumes = []

    def forward(self, volume, valid):
        self.volumes.append(volume.clone())
        return {"rgb": volume[:, 0, 0], "masks": None}


@pytest.mark.parametrize("model_range", [(1.0, 100.0), (0.3, 16.0), None])
@pytest.mark.parametrize("mode", ["interpolation", "extrapolation"])
def test_training_sample_and_eval_of_the_same_triplet_sweep_the_same_planes(tmp_path, model_range, mode):
    root = write_re10k(tmp_path, ["seq"], n=24, w=40, h=30)
    ds = RealEstate10k(root, width=40, height=30)  # the stored size: the same pixels in both paths
    sample = ds.sample(3, mode)
    seq = ds.sequences[0]
    names = [seq.frames[i].timestamp for i in range(len(seq.frames))]
    idx = [round(float(c.center[0]) / 0.02) for c in sample.sources + [sample.target]]

    probe = Probe(5, model_range)
    train_volume = psv_batch([sample], probe.num_planes, probe.depth_range).volume

    sc = load_scene(root / "seq.txt")
    assert sc.units == "realestate10k" and sc.depth_range is None
    inputs = [sc.view(names[i]) for i in idx[:2]]
    target = sc.view(names[idx[2]])
    plan = plan_depth(inputs, probe, scene_range=sc.depth_range, units=sc.units)
    assert plan.scale == 1.0
    assert (plan.plane_near, plan.plane_far) == (model_range or (1.0, 100.0))
    evaluate_views(inputs, [target], probe, scene_range=sc.depth_range, units=sc.units)
    (eval_volume,) = probe.volumes
    assert eval_volume.shape == train_volume.shape
    assert torch.allclose(eval_volume, train_volume, atol=1e-5)


def test_fadiv_eval_of_a_realestate10k_scene_does_not_rescale(tmp_path):
    root = write_re10k(tmp_path, ["seq"], n=24, w=40, h=30)
    names = [ln.split()[0] for ln in (root / "seq.txt").read_text().splitlines()[1:]]
    r = CliRunner().invoke(cli, ["eval", str(root / "seq.txt"), "--inputs", f"{names[2]},{names[12]}",
                                 "--targets", names[7], "--model", "fadiv-test-tiny", "--allow-untrained", "--json"])
    assert r.exit_code == 0, r.output
    depth = json.loads(r.stdout[r.stdout.index("{"):])["depth"]
    assert "realestate10k units" in depth and "rescaled" not in depth and "[1, 100]" in depth


def test_preview_of_a_realestate10k_scene_shows_the_range_a_render_sweeps(tmp_path):
    from fadiv_cli.preview import build_preview

    root = write_re10k(tmp_path, ["seq"], n=24, w=40, h=30)
    sc = load_scene(root / "seq.txt")
    views = [sc.views[2], sc.views[12]]
    pv = build_preview(views, [sc.views[7].camera], scene_range=sc.depth_range, units=sc.units, frames=0)
    assert (pv.near, pv.far) == (1.0, 100.0)
    assert "realestate10k units" in pv.depth_source
