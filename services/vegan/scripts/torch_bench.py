#!/usr/bin/env python3
"""VEGAN's training iteration and generation in PyTorch on the CPU, for `aorta bench vegan`.

The same architecture as services/vegan/src/model.rs with VeganConfig::cpu() (channels
64, 64, 48, 32, 16, 8; latent 64; 128x128 at step 5), the same RaSGAN losses (loss.rs) and the
same iteration as train.rs's `iteration`: a discriminator update on detached generated frames,
then a generator update against the updated discriminator, Adam beta1 0, beta2 0.99, eps 1e-8,
at the last step with alpha = 1 (so the fade-in branches are not evaluated, as in Rust).
Prints JSON. Run through ./torch-bench (a pinned venv); not run in CI.
"""

import argparse
import json
import os
import statistics
import time
import warnings

warnings.filterwarnings("ignore", message="Failed to initialize NumPy")

import torch  # noqa: E402
import torch.nn as nn  # noqa: E402
import torch.nn.functional as F  # noqa: E402

LEAKY = 0.2
CHANNELS = [64, 64, 48, 32, 16, 8]
LATENT = 64
LEARNING_RATE = 1e-4  # aorta_vegan::bench::LEARNING_RATE


def conv(cin, cout, k):
    return nn.Conv2d(cin, cout, k, padding="same")


def pixel_norm(x):
    return x / torch.sqrt(x.square().mean(dim=1, keepdim=True) + 1e-8)


def lrelu(x):
    return F.leaky_relu(x, LEAKY)


def mask_pyramid(mask, step):
    levels = [mask]
    for _ in range(step):
        levels.append(F.avg_pool2d(levels[-1], 2))
    return levels[::-1]


class UpBlock(nn.Module):
    def __init__(self, cin, cout):
        super().__init__()
        self.conv1, self.norm1 = conv(cin, cout, 3), nn.BatchNorm2d(cout)
        self.conv2, self.norm2 = conv(cout, cout, 3), nn.BatchNorm2d(cout)

    def forward(self, x):
        x = F.interpolate(x, scale_factor=2, mode="nearest")
        x = lrelu(self.norm1(self.conv1(x)))
        return lrelu(self.norm2(self.conv2(x)))


class Generator(nn.Module):
    def __init__(self, c=CHANNELS, latent=LATENT):
        super().__init__()
        self.c0 = c[0]
        self.initial = nn.Linear(latent, c[0] * 16)
        self.initial_conv = conv(c[0], c[0], 3)
        self.blocks = nn.ModuleList(UpBlock(c[s - 1] + 1, c[s]) for s in range(1, len(c)))
        self.to_output = nn.ModuleList(conv(ch + 1, 1, 1) for ch in c)

    def forward(self, z, masks, step):
        x = self.initial(z).reshape(z.shape[0], self.c0, 4, 4)
        x = lrelu(pixel_norm(x))
        features = lrelu(pixel_norm(self.initial_conv(x)))
        for s in range(step):
            features = self.blocks[s](torch.cat([features, masks[s]], 1))
        return torch.tanh(self.to_output[step](torch.cat([features, masks[step]], 1)))


class DownBlock(nn.Module):
    def __init__(self, cin, cout):
        super().__init__()
        self.conv1, self.conv2 = conv(cin, cin, 3), conv(cin, cout, 3)

    def forward(self, x):
        x = lrelu(self.conv1(x))
        return F.avg_pool2d(lrelu(self.conv2(x)), 2)


def minibatch_stddev(x):
    spread = torch.sqrt((x - x.mean(0, keepdim=True)).square().mean(0, keepdim=True) + 1e-8).mean()
    return torch.ones(x.shape[0], 1, x.shape[2], x.shape[3]) * spread


class Discriminator(nn.Module):
    def __init__(self, c=CHANNELS):
        super().__init__()
        self.c0 = c[0]
        self.from_input = nn.ModuleList(conv(2, ch, 1) for ch in c)
        self.blocks = nn.ModuleList(DownBlock(c[s], c[s - 1]) for s in range(1, len(c)))
        self.final_conv = conv(c[0] + 1, c[0], 3)
        self.final_linear = nn.Linear(c[0] * 16, 1)

    def forward(self, image, mask, step):
        x = lrelu(self.from_input[step](torch.cat([image, mask], 1)))
        for s in range(step, 0, -1):
            x = self.blocks[s - 1](x)
        x = torch.cat([x, minibatch_stddev(x)], 1)
        x = lrelu(self.final_conv(x))
        return self.final_linear(x.reshape(x.shape[0], self.c0 * 16))


def relative(real, fake):
    return real - fake.mean(), fake - real.mean()


def discriminator_loss(real, fake):
    r, f = relative(real, fake)
    return -F.logsigmoid(r).mean() - F.logsigmoid(-f).mean()


def generator_loss(real, fake):
    r, f = relative(real, fake)
    return -F.logsigmoid(f).mean() - F.logsigmoid(-r).mean()


def accuracy(real, fake):
    real, fake = real.flatten().tolist(), fake.flatten().tolist()
    mr, mf = sum(real) / len(real), sum(fake) / len(fake)
    return (sum(r > mf for r in real) + sum(f < mr for f in fake)) / (len(real) + len(fake))


def random_masks(gen, count, side):
    """Discs of random centre and radius, as aorta_vegan::bench::random_masks."""
    u = torch.rand(count, 3, generator=gen)
    cx, cy = side * (0.3 + 0.4 * u[:, 0]), side * (0.3 + 0.4 * u[:, 1])
    r = side * (0.08 + 0.12 * u[:, 2])
    ys, xs = torch.meshgrid(torch.arange(side, dtype=torch.float32), torch.arange(side, dtype=torch.float32), indexing="ij")
    d = torch.hypot(xs[None] - cx[:, None, None], ys[None] - cy[:, None, None])
    return (d < r[:, None, None]).float().unsqueeze(1)


def iteration(g, d, opt_g, opt_d, real, mask, step, gen):
    """One iteration of train.rs's `iteration`."""
    batch = real.shape[0]
    pyramid = mask_pyramid(mask, step)
    fake = g(torch.randn(batch, LATENT, generator=gen), pyramid, step)
    real_logits, fake_logits = d(real, mask, step), d(fake.detach(), mask, step)
    acc = accuracy(real_logits.detach(), fake_logits.detach())
    loss_d = discriminator_loss(real_logits, fake_logits)
    value_d = loss_d.item()
    opt_d.zero_grad(set_to_none=True)
    loss_d.backward()
    opt_d.step()
    fake = g(torch.randn(batch, LATENT, generator=gen), pyramid, step)
    loss_g = generator_loss(d(real, mask, step), d(fake, mask, step))
    value_g = loss_g.item()
    opt_g.zero_grad(set_to_none=True)
    loss_g.backward()
    opt_g.step()
    return value_d, value_g, acc


def timings(ms):
    s = sorted(ms)
    at = lambda q: s[min(len(s) - 1, round((len(s) - 1) * q))]  # nearest rank, as aorta_runtime::percentile
    return {"n": len(s), "median_ms": at(0.5), "p90_ms": at(0.9), "mean_ms": statistics.fmean(s), "min_ms": s[0]}


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--iterations", type=int, default=10, help="timed, after 2 warm-up ones")
    p.add_argument("--generation-batches", type=int, default=10, help="timed batches of 8, after 2 warm-up ones")
    p.add_argument("--threads", type=int, default=2, help="torch.set_num_threads")
    p.add_argument("--seed", type=int, default=1)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(a.seed)
    gen = torch.Generator().manual_seed(a.seed)
    step = len(CHANNELS) - 1
    side = 4 << step
    warm_up = 2

    g, d = Generator(), Discriminator()
    # burn's num_params() also counts BatchNorm's running mean and variance: both counts here.
    count = lambda m: sum(t.numel() for t in m.parameters())
    stats = lambda m: sum(b.numel() for n, b in m.named_buffers() if n.endswith(("running_mean", "running_var")))
    params = {
        "generator": count(g),
        "discriminator": count(d),
        "generator_with_bn_running_stats": count(g) + stats(g),
        "discriminator_with_bn_running_stats": count(d) + stats(d),
    }
    adam = lambda m: torch.optim.Adam(m.parameters(), lr=LEARNING_RATE, betas=(0.0, 0.99), eps=1e-8)
    opt_g, opt_d = adam(g), adam(d)
    real = torch.rand(a.batch, 1, side, side, generator=gen) * 2 - 1
    mask = random_masks(gen, a.batch, side)
    ms, last = [], None
    for k in range(warm_up + a.iterations):
        t = time.perf_counter()
        last = iteration(g, d, opt_g, opt_d, real, mask, step, gen)
        if k >= warm_up:
            ms.append((time.perf_counter() - t) * 1e3)

    g.eval()
    masks = random_masks(gen, 8, side)
    batch_ms = []
    with torch.inference_mode():
        for k in range(warm_up + a.generation_batches):
            t = time.perf_counter()
            frames = g(torch.randn(8, LATENT, generator=gen), mask_pyramid(masks, step), step)
            frames = ((frames + 1) * 127.5).round().clamp(0, 255).to(torch.uint8).reshape(8, side * side)
            _ = [bytes(f.tolist()) for f in frames]  # read back as 8-bit frames, as train::generate
            if k >= warm_up:
                batch_ms.append((time.perf_counter() - t) * 1e3)

    out = {
        "benchmark": "vegan-torch",
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "interop_threads": torch.get_num_interop_threads(),
        "resolution": side,
        "channels": CHANNELS,
        "latent": LATENT,
        "parameters": params,
        "training": {
            "batch": a.batch,
            "warm_up": warm_up,
            "images_per_s": a.batch * a.iterations / (sum(ms) / 1e3),
            "iteration": timings(ms),
            "last_losses": {"d": last[0], "g": last[1], "d_accuracy": last[2]},
        },
        "generation": {
            "batch": 8,
            "warm_up": warm_up,
            "frames_per_s": 8 * a.generation_batches / (sum(batch_ms) / 1e3),
            "batch_timing": timings(batch_ms),
        },
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "2")
    main()
