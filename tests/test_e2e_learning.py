"""The learning path end to end at tiny size, through the CLI: `fadiv synth --format re10k` ->
`fadiv triplets` -> `fadiv train --preset paper-interp` -> `fadiv eval SPLIT --triplets` (the chain
of benchmarks/bench_e2e_cpu.py, which trains a real variant for minutes)."""

from __future__ import annotations

import json
import math

import pytest
import torch
from click.testing import CliRunner

from fadiv_cli.cli import cli
from fadiv_cli.data import RealEstate10k
from fadiv_cli.evaluation.triplets import evaluate_triplets, read_triplets
from fadiv_cli.metrics import psnr
from fadiv_cli.models import get_model
from fadiv_cli.train import load_state, psv_batch

W, H = 32, 24


def invoke(*args):
    r = CliRunner().invoke(cli, [str(a) for a in args])
    assert r.exit_code == 0, r.output
    return r


@pytest.fixture(scope="module")
def chain(tmp_path_factory):
    """Synthetic RealEstate10k data, its test triplets, a trained and an untrained (step 0) run."""
    root = tmp_path_factory.mktemp("e2e")
    data = root / "data"
    invoke("synth", data, "--format", "re10k", "--scenes", 5, "--test-scenes", 1, "--views", 20,
           "--width", W, "--height", H, "--sweep", 1.5, 4)
    invoke("triplets", data / "test", "-o", root / "triplets.txt", "--count", 2)
    common = ["train", "--preset", "paper-interp", "--re10k", data / "train", "--allow-ssim-loss",
              "--variant", "fadiv-test-tiny", "--width", W, "--height", H, "--batch-size", 2, "--val-scenes", 2,
              "--threads", 1, "--lr", 1e-3]
    invoke(*common, "--iterations", 0, "-o", root / "untrained")
    invoke(*common, "--iterations", 4, "--best-from-step", 0, "--val-every", 2, "-o", root / "trained")
    return root


def eval_triplets(root, *model_args):
    r = invoke("eval", root / "data" / "test", "--triplets", root / "triplets.txt", "--json", *model_args)
    return json.loads(r.stdout)


def test_synth_re10k_layout_is_what_training_and_triplets_read(chain):
    data = chain / "data"
    assert sorted(p.name for p in (data / "train").glob("*.txt")) == [f"synth_{i:04d}.txt" for i in range(4)]
    assert [p.name for p in (data / "test").glob("*.txt")] == ["synth_0004.txt"]
    assert len(list((data / "test" / "synth_0004").glob("*.png"))) == 20
    assert {t.sequence for t in read_triplets(chain / "triplets.txt")} == {"synth_0004"}
    assert {t.task for t in read_triplets(chain / "triplets.txt")} == {"interpolation", "extrapolation"}


def test_trained_checkpoint_comes_from_the_preset_path_and_loads(chain):
    trained = load_state(chain / "trained" / "checkpoints" / "last.safetensors")
    untrained = load_state(chain / "untrained" / "checkpoints" / "last.safetensors")
    cfg = trained["extra"]["train_config"]
    assert cfg["preset"] == "paper-interp" and cfg["synthetic"] is False and cfg["extrapolation_prob"] == 0.0
    assert cfg["re10k_val_fraction"] == 0.2  # synth_0000 is the held-out validation sequence
    assert trained["step"] == 4 and untrained["step"] == 0
    assert any(not torch.equal(trained["model"][k], untrained["model"][k]) for k in trained["model"])
    vals = [json.loads(ln) for ln in (chain / "trained" / "log.jsonl").read_text().splitlines()]
    assert [e["step"] for e in vals if e["event"] == "val"] == [0, 2, 4]
    assert (chain / "trained" / "checkpoints" / "best.safetensors").is_file()


def test_eval_of_the_triplets_is_finite_for_trained_untrained_and_classic(chain):
    runs = {"trained": eval_triplets(chain, "--checkpoint", chain / "trained" / "checkpoints" / "best.safetensors"),
            "untrained": eval_triplets(chain, "--checkpoint", chain / "untrained" / "checkpoints" / "last.safetensors"),
            "classic": eval_triplets(chain, "--model", "classic")}
    for name, res in runs.items():
        assert set(res["tasks"]) == {"interpolation", "extrapolation"}, name
        for m in res["tasks"].values():
            assert m["count"] == 2 and math.isfinite(m["psnr"]) and 0 < m["ssim"] <= 1
    # the network's planes are its own, in the dataset's units, as in training
    assert runs["trained"]["planes"] == 4
    assert runs["trained"]["depth"] == ["depth range [1, 100] (realestate10k units, as in training: no rescale)"]
    # classic on exact synthetic views: well above an untrained tiny network
    for task in ("interpolation", "extrapolation"):
        assert runs["classic"]["tasks"][task]["psnr"] > runs["untrained"]["tasks"][task]["psnr"] + 3


def frames_sample(ds, sequence: str, sources: list[str], target: str, task: str):
    """The training sample of given frames (timestamps as in the camera file) of a sequence, made
    exactly as the drawn ones."""
    seq = next(s for s in ds.sequences if s.name == sequence)
    index = {f.timestamp: i for i, f in enumerate(seq.frames)}
    return ds.sample_frames(seq, [index[t] for t in sources], index[target], task)


def test_eval_scores_the_triplets_as_the_training_loader_sees_them(chain):
    """The same checkpoint on the list's triplets: `fadiv eval --triplets` and the training data path
    (RealEstate10k loader -> psv_batch -> network) give the same PSNR per triplet."""
    split = chain / "data" / "test"
    triplets = read_triplets(chain / "triplets.txt")
    model = get_model(None, checkpoint=chain / "trained" / "checkpoints" / "last.safetensors")
    evaluated = []
    evaluate_triplets(split, triplets, model, on_triplet=lambda i, t, res: evaluated.append(res.targets[0].psnr))
    ds = RealEstate10k(split, W, H)
    for t, got in zip(triplets, evaluated):
        s = frames_sample(ds, t.sequence, list(t.sources), t.target, t.task)
        b = psv_batch([s], model.num_planes, model.depth_range)
        with torch.no_grad():
            pred = model(b.volume, b.valid)["rgb"]
        assert psnr(pred, b.target)[0] == pytest.approx(got, abs=1e-4)
    cli_means = eval_triplets(chain, "--checkpoint", chain / "trained" / "checkpoints" / "last.safetensors")["tasks"]
    for task in ("interpolation", "extrapolation"):
        mine = [p for t, p in zip(triplets, evaluated) if t.task == task]
        assert cli_means[task]["psnr"] == pytest.approx(sum(mine) / len(mine), abs=1e-4)


def test_eval_sweeps_the_planes_the_training_sample_of_each_triplet_has(chain):
    """A probe network that keeps its input: the plane sweep volume `fadiv eval --triplets` builds
    for each listed triplet is the one the training loader builds for the same frames."""
    from conftest import StandIn

    class Probe(StandIn):
        def __init__(self):
            super().__init__(planes=5, views=2, depth_range=(1.0, 100.0), name="probe")
            self.volumes = []

        def forward(self, volume, valid):
            self.volumes.append(volume.clone())
            return super().forward(volume, valid)

    split = chain / "data" / "test"
    triplets = read_triplets(chain / "triplets.txt")
    probe = Probe()
    evaluate_triplets(split, triplets, probe)
    ds = RealEstate10k(split, W, H)
    assert len(probe.volumes) == len(triplets)
    for t, seen in zip(triplets, probe.volumes):
        s = frames_sample(ds, t.sequence, list(t.sources), t.target, t.task)
        assert s.depth_range == (1.0, 100.0)
        trained_on = psv_batch([s], probe.num_planes, probe.depth_range).volume
        assert seen.shape == trained_on.shape and torch.allclose(seen, trained_on, atol=1e-5)
