"""Metrics on known answers, and against scikit-image's SSIM."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from skimage.data import astronaut, chelsea
from skimage.metrics import structural_similarity

from fadiv_cli import metrics


def chw(a: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32)).permute(2, 0, 1)


def sk_ssim(a: torch.Tensor, b: torch.Tensor) -> float:
    return float(
        structural_similarity(
            a.permute(1, 2, 0).numpy(), b.permute(1, 2, 0).numpy(), gaussian_weights=True, sigma=1.5,
            use_sample_covariance=False, data_range=1, channel_axis=-1,
        )
    )


@pytest.fixture(scope="module")
def astro() -> torch.Tensor:
    return chw(astronaut() / 255.0)  # (3, 512, 512)


def test_identical_images_infinite_psnr_and_ssim_one(astro):
    img = astro[:, 100:180, 200:300]
    assert metrics.psnr(img, img) == [math.inf]
    assert metrics.ssim(img, img)[0] == pytest.approx(1.0, abs=1e-12)
    assert metrics.json_number(math.inf) is None
    assert metrics.json_number(21.5) == 21.5
    assert metrics.mean([20.0, math.inf]) == math.inf
    assert metrics.mean([20.0, 30.0]) == 25.0


def test_known_error_gives_exact_psnr():
    # +-0.1 on every pixel: MSE = 0.01, PSNR = 20 dB exactly
    gt = torch.full((3, 32, 40), 0.5, dtype=torch.float64)
    sign = (torch.arange(32 * 40).reshape(32, 40) % 2 * 2 - 1).double()
    pred = gt + 0.1 * sign
    assert metrics.psnr(pred, gt)[0] == pytest.approx(20.0, abs=1e-9)
    # a quarter of that error amplitude: 12.04 dB better
    assert metrics.psnr(gt + 0.025 * sign, gt)[0] == pytest.approx(20.0 + 20 * math.log10(4), abs=1e-9)


def test_gaussian_noise_level_gives_expected_psnr():
    g = torch.Generator().manual_seed(1)
    gt = torch.full((3, 128, 128), 0.5)
    sigma = 0.05  # far from the clip limits: 10 sigma
    pred = gt + sigma * torch.randn(gt.shape, generator=g)
    expected = -20 * math.log10(sigma)  # 26.02 dB
    assert metrics.psnr(pred, gt)[0] == pytest.approx(expected, abs=0.05)


@pytest.mark.parametrize("crop_box", [(0, 0, 200, 240), (150, 180, 120, 160), (300, 20, 180, 96)])
@pytest.mark.parametrize("distortion", ["noise", "blur", "shift", "gamma"])
def test_ssim_agrees_with_scikit_image(astro, crop_box, distortion):
    import cv2

    y, x, h, w = crop_box
    gt = astro[:, y : y + h, x : x + w].contiguous()
    a = gt.permute(1, 2, 0).numpy()
    if distortion == "noise":
        rng = np.random.default_rng(0)
        b = np.clip(a + rng.normal(0, 0.08, a.shape), 0, 1)
    elif distortion == "blur":
        b = cv2.GaussianBlur(a, (7, 7), 2.0)
    elif distortion == "shift":
        b = np.roll(a, (2, -3), axis=(0, 1))
    else:
        b = a**1.6
    pred = chw(b)
    ours = metrics.ssim(pred, gt)[0]
    assert ours == pytest.approx(sk_ssim(pred, gt), abs=1e-3)
    assert 0.0 < ours < 1.0


def test_ssim_agrees_on_a_second_image_and_non_square_size():
    gt = chw(chelsea() / 255.0)[:, :, :301]  # (3, 300, 301)
    pred = gt.flip(2)  # a strong distortion: mirror
    assert metrics.ssim(pred, gt)[0] == pytest.approx(sk_ssim(pred, gt), abs=1e-3)


def test_batch_gives_one_value_per_image(astro):
    gt = torch.stack([astro[:, :64, :64], astro[:, 64:128, 64:128]])  # (2, 3, 64, 64)
    pred = gt.clone()
    pred[1] = pred[1] * 0.9
    p = metrics.psnr(pred, gt)
    s = metrics.ssim(pred, gt)
    assert p[0] == math.inf and math.isfinite(p[1])
    assert s[0] == pytest.approx(1.0) and s[1] < 1.0
    assert s[1] == pytest.approx(sk_ssim(pred[1], gt[1]), abs=1e-3)


def test_crop_excludes_the_border(astro):
    gt = astro[:, :80, :96].contiguous()
    pred = gt.clone()
    pred[:, :4] = 0.0  # damage a 4-pixel band at the top
    pred[:, :, -3:] = 1.0  # and 3 pixels on the right
    assert math.isfinite(metrics.psnr(pred, gt)[0])
    assert metrics.psnr(pred, gt, crop=4) == [math.inf]
    assert math.isfinite(metrics.psnr(pred, gt, crop=3)[0])
    cropped = sk_ssim(pred[:, 5:-5, 5:-5].contiguous(), gt[:, 5:-5, 5:-5].contiguous())
    assert metrics.ssim(pred, gt, crop=5)[0] == pytest.approx(cropped, abs=1e-3)


def test_bad_shapes_are_refused(astro):
    with pytest.raises(ValueError, match="differ in shape"):
        metrics.psnr(astro[:, :10, :10], astro[:, :10, :11])
    with pytest.raises(ValueError, match="leaves nothing"):
        metrics.psnr(astro[:, :10, :10], astro[:, :10, :10], crop=5)
    with pytest.raises(ValueError, match="at least 11x11"):
        metrics.ssim(astro[:, :10, :40], astro[:, :10, :40])


def test_error_image_is_zero_for_identical_and_bright_for_different(astro):
    img = astro[:, :20, :30]
    assert metrics.error_image(img, img).abs().max() == 0
    err = metrics.error_image(torch.zeros(3, 4, 4), torch.ones(3, 4, 4))
    assert err.shape == (3, 4, 4) and torch.all(err == 1.0)


# ---------------------------------------------------------------------------------------------
# LPIPS-VGG: the loader and the computation, with random weights in the real file layouts.


def vgg16_features_reference():
    """torchvision's vgg16().features layer list, built here without torchvision."""
    nn = torch.nn
    cfg = [64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512, "M", 512, 512, 512, "M"]
    layers, c = [], 3
    for v in cfg:
        if v == "M":
            layers.append(nn.MaxPool2d(2, 2))
        else:
            layers += [nn.Conv2d(c, v, 3, padding=1), nn.ReLU(inplace=False)]
            c = v
    return nn.Sequential(*layers)


@pytest.fixture(scope="module")
def lpips_files(tmp_path_factory):
    torch.manual_seed(0)
    vgg = vgg16_features_reference()
    for m in vgg:
        if isinstance(m, torch.nn.Conv2d):
            torch.nn.init.kaiming_normal_(m.weight, nonlinearity="relu")
            torch.nn.init.uniform_(m.bias, -0.05, 0.05)
    d = tmp_path_factory.mktemp("lpips")
    vgg_path = d / "vgg16.pth"
    torch.save({f"features.{k}": v for k, v in vgg.state_dict().items()}, vgg_path)
    lins = {f"lin{i}.model.1.weight": torch.rand(1, c, 1, 1) for i, c in enumerate((64, 128, 256, 512, 512))}
    lin_path = d / "vgg_lin.pth"
    torch.save(lins, lin_path)
    return vgg, lins, vgg_path, lin_path


def lpips_reference(vgg, lins, a, b):
    """LPIPS as the lpips package computes it: slices [0:4] [4:9] [9:16] [16:23] [23:30] of the
    torchvision layer list, scaling layer, unit-normalised features, 1x1 lin conv, spatial mean."""
    shift = torch.tensor([-0.030, -0.088, -0.188]).view(1, 3, 1, 1)
    scale = torch.tensor([0.458, 0.448, 0.450]).view(1, 3, 1, 1)
    bounds = [(0, 4), (4, 9), (9, 16), (16, 23), (23, 30)]

    def feats(x):
        h = ((x * 2 - 1) - shift) / scale
        out = []
        for lo, hi in bounds:
            h = vgg[lo:hi](h)
            out.append(h)
        return out

    total = 0.0
    for i, (fa, fb) in enumerate(zip(feats(a), feats(b))):
        fa = fa / (fa.pow(2).sum(1, keepdim=True).sqrt() + 1e-10)
        fb = fb / (fb.pow(2).sum(1, keepdim=True).sqrt() + 1e-10)
        total += torch.nn.functional.conv2d((fa - fb) ** 2, lins[f"lin{i}.model.1.weight"]).mean().item()
    return total


def test_lpips_matches_the_reference_layout(astro, lpips_files):
    vgg, lins, vgg_path, lin_path = lpips_files
    lp = metrics.LpipsVGG.from_files(vgg_path, lin_path)
    a = astro[:, 200:264, 200:264].contiguous()
    b = (a + 0.1 * torch.randn(a.shape, generator=torch.Generator().manual_seed(2))).clamp(0, 1)
    with torch.inference_mode():
        ref = lpips_reference(vgg.eval(), lins, a[None], b[None])
    ours = lp(b, a)[0]
    assert ours == pytest.approx(ref, rel=1e-4)
    assert lp(a, a)[0] == pytest.approx(0.0, abs=1e-9)
    assert lp(a, b)[0] == pytest.approx(ours, rel=1e-5)  # symmetric
    worse = (a + 0.3 * torch.randn(a.shape, generator=torch.Generator().manual_seed(3))).clamp(0, 1)
    assert lp(worse, a)[0] > ours > 0


def test_lpips_loader_refuses_wrong_files(tmp_path, lpips_files):
    _, lins, vgg_path, lin_path = lpips_files
    with pytest.raises(metrics.LpipsWeightError, match="does not exist"):
        metrics.LpipsVGG.from_files(tmp_path / "missing.pth", lin_path)
    junk = tmp_path / "junk.pth"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(metrics.LpipsWeightError, match="cannot be read"):
        metrics.LpipsVGG.from_files(junk, lin_path)
    # the linear-layer file given in place of the VGG16 one
    with pytest.raises(metrics.LpipsWeightError, match="no tensor named features.0.weight"):
        metrics.LpipsVGG.from_files(lin_path, lin_path)
    bad = dict(lins)
    bad["lin2.model.1.weight"] = torch.rand(1, 64, 1, 1)
    bad_path = tmp_path / "bad_lin.pth"
    torch.save(bad, bad_path)
    with pytest.raises(metrics.LpipsWeightError, match=r"lin2.model.1.weight has shape \(1, 64, 1, 1\)"):
        metrics.LpipsVGG.from_files(vgg_path, bad_path)


# ---------------------------------------------------------------------------------------------
# SSIM: the evaluation SSIM is scikit-image's; it must give the numbers of the torch implementation
# that the benchmark tables were made with (kept here as the reference).


def ssim_torch_reference(pred: torch.Tensor, target: torch.Tensor) -> float:
    """The former torch SSIM of fadiv_cli.metrics: separable 11-tap Gaussian (sigma 1.5), valid
    convolution, float64, mean over the map and channels. (3, H, W) each."""
    p, t = pred[None].double(), target[None].double()
    C = p.shape[1]
    x = torch.arange(-5, 6, dtype=torch.float64)
    g = torch.exp(-0.5 * (x / 1.5) ** 2)
    g = g / g.sum()
    gx, gy = g.view(1, 1, 1, 11).expand(C, 1, 1, 11), g.view(1, 1, 11, 1).expand(C, 1, 11, 1)

    def blur(a):
        return torch.nn.functional.conv2d(torch.nn.functional.conv2d(a, gx, groups=C), gy, groups=C)

    c1, c2 = 0.01**2, 0.03**2
    mu_p, mu_t = blur(p), blur(t)
    var_p, var_t, cov = blur(p * p) - mu_p**2, blur(t * t) - mu_t**2, blur(p * t) - mu_p * mu_t
    m = (2 * mu_p * mu_t + c1) * (2 * cov + c2) / ((mu_p**2 + mu_t**2 + c1) * (var_p + var_t + c2))
    return float(m.mean())


@pytest.mark.parametrize("size", [(11, 11), (64, 48), (378, 504)])
@pytest.mark.parametrize("distortion", ["noise", "shift", "dark"])
def test_ssim_equals_the_former_torch_implementation(astro, size, distortion):
    h, w = size
    gt = torch.nn.functional.interpolate(astro[None], size=(h, w), mode="area")[0]
    if distortion == "noise":
        pred = (gt + 0.1 * torch.randn(gt.shape, generator=torch.Generator().manual_seed(4))).clamp(0, 1)
    elif distortion == "shift":
        pred = torch.roll(gt, shifts=(1, 2), dims=(1, 2))
    else:
        pred = gt * 0.3
    assert metrics.ssim(pred, gt)[0] == pytest.approx(ssim_torch_reference(pred, gt), abs=1e-12)
    assert metrics.ssim(pred, gt, crop=0) == metrics.ssim(pred[None], gt[None])


def test_ssim_on_float32_and_float64_inputs_agree(astro):
    gt = astro[:, :40, :60].contiguous()
    pred = (gt * 0.8 + 0.1).contiguous()
    assert metrics.ssim(pred, gt)[0] == pytest.approx(metrics.ssim(pred.double(), gt.double())[0], abs=1e-12)
