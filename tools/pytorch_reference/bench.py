"""PyTorch CPU reference for `commonrep bench` (issue 13): the same networks, losses and Adam.

A measuring tool, never a dependency of commonrep: run it from a virtual environment outside
the repository (README.md beside this file). It prints one JSON line with the fields of
`commonrep bench` that it can compare: train_pairs_per_s, infer_ms_per_image (batch 1) and
infer_batched_ms_per_image (batch 8), timed as commonrep times them (2 warm-up steps, then
`--steps` timed ones; inference in eval mode without gradients).

Networks (model/src/generator.rs): per level a 3x3 convolution ("same" padding), optional batch
norm, ReLU, then 2x2 max pooling; the decoder upsamples by nearest neighbour, optionally
concatenates the encoder's features of that level, and runs the same block; a 1x1 head and a
sigmoid. Losses (model/src/loss.rs, norm l1_mean): Common Edges
`mean|k1 - k2| + mean|k1 - t| + mean|k2 - t|`, Double Siamese
`d(k11, k21) + d(k12, k22) + |d(k11, k12) - delta| + |d(k21, k22) - delta|`.
"""

import argparse
import json
import time

import torch
from torch import nn
import torch.nn.functional as F

WARMUP = 2
INFER_BATCH = 8


class Block(nn.Sequential):
    def __init__(self, cin, cout, batch_norm):
        layers = [nn.Conv2d(cin, cout, 3, padding=1)]
        if batch_norm:
            layers.append(nn.BatchNorm2d(cout))
        layers.append(nn.ReLU())
        super().__init__(*layers)


class Generator(nn.Module):
    def __init__(self, channels, batch_norm, skips):
        super().__init__()
        self.skips = skips
        self.encoder = nn.ModuleList(
            Block(1 if i == 0 else channels[i - 1], c, batch_norm) for i, c in enumerate(channels)
        )
        decoder = []
        for j in reversed(range(len(channels))):
            out = channels[0] if j == 0 else channels[j - 1]
            inp = 2 * channels[j] if skips else channels[j]
            decoder.append(Block(inp, out, batch_norm))
        self.decoder = nn.ModuleList(decoder)
        self.head = nn.Conv2d(channels[0], 1, 1)

    def forward(self, x):
        features = []
        for block in self.encoder:
            f = block(x)
            x = F.max_pool2d(f, 2)
            features.append(f)
        for block in self.decoder:
            x = F.interpolate(x, scale_factor=2.0, mode="nearest")
            skip = features.pop()
            if self.skips:
                x = torch.cat([x, skip], 1)
            x = block(x)
        return torch.sigmoid(self.head(x))


def distance(a, b):
    return (a - b).abs().flatten(1).mean(1)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--network", choices=["quickstart", "paper"], default="quickstart")
    parser.add_argument("--width", type=int, default=None)
    parser.add_argument("--height", type=int, default=None)
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--threads", type=int, default=None)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    if args.network == "quickstart":
        channels, batch_norm, skips, double = [16, 32, 64, 128], True, True, False
        w, h = args.width or 160, args.height or 80
    else:
        channels, batch_norm, skips, double = [32, 64, 128, 256], False, False, True
        w, h = args.width or 320, args.height or 160
    image_net = Generator(channels, batch_norm, skips)
    depth_net = Generator(channels, batch_norm, skips)
    params = list(image_net.parameters()) + list(depth_net.parameters())
    optim = torch.optim.Adam(params, lr=1e-3, betas=(0.9, 0.999))
    b = args.batch
    image = torch.rand(b, 1, h, w)
    depth = torch.rand(b, 1, h, w)
    image2 = torch.rand(b, 1, h, w)
    depth2 = torch.rand(b, 1, h, w)
    target = (torch.rand(b, 1, h, w) > 0.8).float()
    delta = torch.rand(b)

    def step():
        optim.zero_grad(set_to_none=True)
        k1 = image_net(image)
        k2 = depth_net(depth)
        if double:
            k12 = image_net(image2)
            k22 = depth_net(depth2)
            loss = (
                distance(k1, k2).mean()
                + distance(k12, k22).mean()
                + (distance(k1, k12) - delta).abs().mean()
                + (distance(k2, k22) - delta).abs().mean()
            )
        else:
            loss = (k1 - k2).abs().mean() + (k1 - target).abs().mean() + (k2 - target).abs().mean()
        loss.backward()
        optim.step()
        return loss.item()

    image_net.train()
    depth_net.train()
    timed = 0.0
    for i in range(WARMUP + args.steps):
        t = time.perf_counter()
        step()
        if i >= WARMUP:
            timed += time.perf_counter() - t
    pairs_per_s = args.steps * b / timed

    image_net.eval()

    def ms_per_image(n):
        x = torch.rand(n, 1, h, w)
        total = 0.0
        with torch.no_grad():
            for i in range(WARMUP + args.steps):
                t = time.perf_counter()
                image_net(x).numpy()
                if i >= WARMUP:
                    total += time.perf_counter() - t
        return 1000.0 * total / (args.steps * n)

    print(
        json.dumps(
            {
                "backend": "pytorch-cpu",
                "torch": torch.__version__,
                "threads": torch.get_num_threads(),
                "network": args.network,
                "width": w,
                "height": h,
                "batch": b,
                "train_pairs_per_s": pairs_per_s,
                "infer_ms_per_image": ms_per_image(1),
                "infer_batched_ms_per_image": ms_per_image(INFER_BATCH),
            }
        )
    )


if __name__ == "__main__":
    main()
