"""Depth noise statistics and the shared preprocessing function (torch and numpy)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from guide.config import ConfigError
from guide.config.sensors import CameraConfig, DepthNoiseConfig
from guide.sensors.noise import DepthNoise
from guide.sensors.preprocess import preprocess_depth

CFG = CameraConfig()
ONLY_GAUSS = DepthNoiseConfig(dropout=False, quantize=False)


def gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def frames(n, value=2.0, h=60, w=86):
    return torch.full((n, h, w), value, dtype=torch.float32)


def test_gaussian_sigma_and_valid_pixels_only():
    d = frames(16)
    d[:, :5] = CFG.far  # a band of misses: invalid, must stay exactly far
    out = DepthNoise(ONLY_GAUSS, 16, seed=3)(d)
    e = (out - d)[:, 5:]
    assert abs(float(e.std()) - 0.03) < 1e-3
    assert abs(float(e.mean())) < 5e-4
    assert torch.equal(out[:, :5], d[:, :5])
    # the distribution is Gaussian: ~68.3 % within one sigma, ~95.4 % within two
    assert abs(float((e.abs() < 0.03).float().mean()) - 0.6827) < 0.01
    assert abs(float((e.abs() < 0.06).float().mean()) - 0.9545) < 0.005


def test_quantization_step_exactly_001():
    d = torch.rand(8, 60, 86, generator=gen()) * 4.8 + 0.1
    out = DepthNoise(DepthNoiseConfig(gaussian=False, dropout=False), 8, seed=0)(d)
    k = out.double() / 0.01
    assert torch.all((k - k.round()).abs() < 1e-3)
    assert torch.all((out - d).abs() <= 0.005 + 1e-6)
    assert len(torch.unique(torch.round(k))) > 400  # many levels, one 0.01 m apart
    steps = torch.diff(torch.unique(out.double()))
    assert torch.allclose(steps, torch.full_like(steps, 0.01), atol=1e-5)


def test_dropout_fraction_matches_config():
    cfg = DepthNoiseConfig(gaussian=False, quantize=False, dropout_regions=1,
                           dropout_prob=0.4, dropout_min_frac=0.1, dropout_max_frac=0.3)  # fmt: skip
    n, h, w = 1024, 60, 86
    noise = DepthNoise(cfg, n, seed=1)
    rects = noise.dropout_rects(h, w)
    out = noise(frames(n))
    dropped = out == CFG.far
    # exactly the announced rectangles are dropped
    ii = torch.arange(h)[None, :, None]
    jj = torch.arange(w)[None, None, :]
    r = rects[:, 0]
    inside = ((ii >= r[:, 0, None, None]) & (ii < r[:, 2, None, None])
              & (jj >= r[:, 1, None, None]) & (jj < r[:, 3, None, None]))  # fmt: skip
    assert torch.equal(dropped, inside)
    # expected fraction: p * E[h] * E[w] / (H W), sides uniform integers in [min, max]
    eh = (round(0.1 * h) + round(0.3 * h)) / 2
    ew = (round(0.1 * w) + round(0.3 * w)) / 2
    expect = 0.4 * eh * ew / (h * w)
    frac = float(dropped.float().mean())
    assert abs(frac - expect) < 0.1 * expect
    active = float((r[:, 2] > r[:, 0]).float().mean())
    assert abs(active - 0.4) < 0.05


def test_stage_order_and_switches():
    d = torch.rand(4, 60, 86, generator=gen()) * 4 + 0.5
    noise = DepthNoise(DepthNoiseConfig(), 4, seed=5)
    g = noise.apply(d, stages=("gaussian",), advance=False)
    gd = noise.apply(d, stages=("gaussian", "dropout"), advance=False)
    full = noise.apply(d, advance=False)
    assert not torch.equal(g, d)
    drop = gd != g
    assert torch.all(gd[drop] == CFG.far) and drop.any()
    q = torch.floor(gd / 0.01 + 0.5) * 0.01
    diff = (full - q).abs()
    # rounding of exact half-steps may differ by one step between kernel and torch arithmetic
    assert float((diff > 1e-6).float().mean()) < 1e-3 and float(diff.max()) < 0.0101
    off = DepthNoise(DepthNoiseConfig(gaussian=False, dropout=False, quantize=False), 4, seed=5)
    assert torch.equal(off(d), d)
    with pytest.raises(ValueError, match="unknown noise stages"):
        noise.apply(d, stages=("blur",))


def test_deterministic_per_seed_and_independent_of_batch():
    d = torch.rand(8, 60, 86, generator=gen()) * 4 + 0.5
    a = DepthNoise(DepthNoiseConfig(), 8, seed=11)
    b = DepthNoise(DepthNoiseConfig(), 8, seed=11)
    c = DepthNoise(DepthNoiseConfig(), 8, seed=12)
    small = DepthNoise(DepthNoiseConfig(), 3, seed=11, num_threads=1)
    a1, b1, c1, s1 = a(d), b(d), c(d), small(d[:3])
    assert torch.equal(a1, b1)
    assert not torch.equal(a1, c1)
    assert torch.equal(a1[:3], s1)  # env i's noise depends on (seed, i, frame) only
    assert not torch.equal(a1, a(d))  # the next frame draws new noise
    assert not torch.equal(a1[0], a1[1])  # envs draw different noise


def test_preprocess_output_range_shape_and_mapping():
    noise = DepthNoise(DepthNoiseConfig(), 6, seed=0)
    # 2x2 blocks from well inside to far outside [near, far] on both sides
    coarse = torch.rand(6, 30, 43, generator=gen()) * 8.0 + 0.005
    coarse[:, 0, 0], coarse[:, 0, 1] = 0.005, 9.0
    d = coarse.repeat_interleave(2, 1).repeat_interleave(2, 2)
    out = preprocess_depth(d, CFG, noise)
    assert out.shape == (6, 30, 43) and out.dtype == torch.float32
    assert float(out.min()) >= -0.5 and float(out.max()) <= 0.5
    assert float(out.min()) == -0.5 and float(out.max()) == 0.5  # the bounds are reached
    # without noise: near -> -0.5, far -> +0.5, linear in between, 2x2 average pooling
    x = torch.full((1, 60, 86), 2.55)
    x[0, 0, 0], x[0, 0, 1], x[0, 1, 0], x[0, 1, 1] = 0.1, 5.0, 0.1, 5.0
    y = preprocess_depth(x, CFG)
    assert y[0, 0, 0] == pytest.approx(0.0, abs=1e-6)
    assert torch.allclose(y[0, 1:], torch.zeros(29, 43), atol=1e-6)
    assert preprocess_depth(torch.full((1, 60, 86), 0.05), CFG).eq(-0.5).all()
    assert preprocess_depth(torch.full((1, 60, 86), 9.0), CFG).eq(0.5).all()


def test_preprocess_numpy_equals_torch_and_invalid_pixels():
    d = torch.rand(3, 60, 86, generator=gen()) * 5
    d[0, 3, 4] = float("nan")
    d[1, 7, 7] = 0.0
    d[2, 8, 9] = float("inf")
    t = preprocess_depth(d, CFG)
    n = preprocess_depth(d.numpy(), CFG)
    assert isinstance(n, np.ndarray) and n.dtype == np.float32 and n.shape == (3, 30, 43)
    assert np.allclose(t.numpy(), n, atol=1e-6)
    ref = d.clone()
    ref[0, 3, 4] = ref[1, 7, 7] = ref[2, 8, 9] = CFG.far  # invalid -> far, as dropout does
    assert torch.allclose(preprocess_depth(ref, CFG), t, atol=1e-6)
    # a single (H, W) frame works too (the onboard runner)
    assert preprocess_depth(d[0].numpy(), CFG).shape == (30, 43)


def test_preprocess_crops_full_frame_and_accepts_multiples():
    crop = torch.rand(2, 60, 86, generator=gen()) * 4 + 0.5
    full = torch.full((2, 60, 106), 0.2)  # the margins must be cropped away
    full[:, :, 10:96] = crop
    a = preprocess_depth(crop, CFG)
    assert torch.allclose(preprocess_depth(full, CFG), a, atol=1e-6)
    # a D435i stream at 480x848 (k = 8) whose 8x8 blocks repeat the 60x106 frame
    big = full.repeat_interleave(8, dim=1).repeat_interleave(8, dim=2).numpy()
    assert big.shape == (2, 480, 848)
    assert np.allclose(preprocess_depth(big, CFG), a.numpy(), atol=1e-5)
    crop4 = crop.repeat_interleave(4, 1).repeat_interleave(4, 2)  # 240x344 crop-shaped
    assert torch.allclose(preprocess_depth(crop4, CFG), a, atol=1e-5)
    for shape in ((2, 60, 100), (2, 61, 86), (2, 120, 86), (86,)):
        with pytest.raises(ValueError, match="neither|shape"):
            preprocess_depth(torch.ones(shape), CFG)
    with pytest.raises(ValueError, match="CameraConfig"):
        preprocess_depth(crop, DepthNoiseConfig())
    with pytest.raises(ValueError, match="torch.Tensor or numpy"):
        preprocess_depth([[1.0]], CFG)


def test_noise_errors():
    with pytest.raises(ValueError, match=r"\(4, H, W\)"):
        DepthNoise(DepthNoiseConfig(), 4, seed=0)(frames(3))
    with pytest.raises(ConfigError, match="sigma"):
        DepthNoiseConfig(sigma=-1.0)
    with pytest.raises(ConfigError, match="dropout_min_frac"):
        DepthNoiseConfig(dropout_min_frac=0.5, dropout_max_frac=0.2)
    with pytest.raises(ConfigError, match="quant_step"):
        DepthNoiseConfig(quant_step=0.0)


def test_noise_accepts_numpy_like_torch():
    d = torch.rand(4, 60, 86, generator=gen(3)) * 4 + 0.5
    a = DepthNoise(DepthNoiseConfig(), 4, seed=21)(d)
    b = DepthNoise(DepthNoiseConfig(), 4, seed=21)(d.numpy())
    assert isinstance(b, np.ndarray) and np.array_equal(a.numpy(), b)
    pa = preprocess_depth(d, CFG, DepthNoise(DepthNoiseConfig(), 4, seed=21))
    pb = preprocess_depth(d.numpy(), CFG, DepthNoise(DepthNoiseConfig(), 4, seed=21))
    assert np.allclose(pa.numpy(), pb, atol=1e-6)


def test_preprocess_imports_without_torch_or_warp():
    """The onboard runner has numpy only: the shared function must import without torch."""
    import subprocess
    import sys

    code = (
        "import sys; sys.modules['torch'] = None; sys.modules['warp'] = None\n"
        "import numpy as np\n"
        "from guide.sensors.preprocess import preprocess_depth\n"
        "from guide.config.sensors import CameraConfig\n"
        "print(preprocess_depth(np.full((480, 848), 2.55, np.float32), CameraConfig()).max())\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert abs(float(out.stdout.strip())) < 1e-6


def test_fused_noise_clip_equals_separate_steps():
    """preprocess_depth with noise fuses invalid->far and the clip into the noise pass; the
    values equal the steps run one by one."""
    d = torch.rand(5, 60, 86, generator=gen(8)) * 7 - 1  # negatives, sub-near, beyond far
    d[0, 2, 3] = float("nan")
    d[1, 4, 5] = float("inf")
    d[2, 6, 7] = float("-inf")
    cfg = DepthNoiseConfig(dropout_prob=0.9)
    fused = DepthNoise(cfg, 5, seed=4).apply(d, clip=(CFG.near, CFG.far))
    sep = DepthNoise(cfg, 5, seed=4).apply(torch.where(d > 0, d, CFG.far))
    sep = sep.clamp(CFG.near, CFG.far)
    assert torch.equal(fused, sep)
    a = preprocess_depth(d, CFG, DepthNoise(cfg, 5, seed=4))
    off = DepthNoiseConfig(gaussian=False, dropout=False, quantize=False)
    assert torch.allclose(preprocess_depth(d, CFG, DepthNoise(off, 5, seed=4)),
                          preprocess_depth(d, CFG), atol=1e-6)  # fmt: skip
    ref = preprocess_depth(sep, CFG)  # sep is already valid and clipped
    assert torch.allclose(a, ref, atol=1e-6)


def test_noise_state_round_trip():
    d = torch.rand(3, 60, 86, generator=gen(5)) * 4 + 0.5
    a = DepthNoise(DepthNoiseConfig(), 3, seed=9)
    a(d)
    state = a.state_dict()
    expect = a(d)
    b = DepthNoise(DepthNoiseConfig(), 3, seed=0)
    b.load_state_dict(state)
    assert torch.equal(b(d), expect)
    with pytest.raises(ValueError, match="shape"):
        DepthNoise(DepthNoiseConfig(), 4, seed=0).load_state_dict(state)
