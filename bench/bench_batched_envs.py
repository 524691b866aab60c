"""Would batching inference across envs pay? Place-net cost per env, one env vs k envs per forward.

The fast planner (:class:`torchrl_pp.policy.inference.PickPlacePolicy`) already batches each env's
rotations: the 37 rotated crops go through the Place NN trunk in 4 buckets of ~9 images. Planning
k envs together would make those batches k times larger. This bench times exactly that part (the
Place NN trunk + reward head on one bucket of rotated crops at the paper's size, ~90 % of an
action's FLOP), for one env's bucket and for k envs' buckets stacked, interleaved, and prints the
time per env of each and their ratio. A ratio near 1 means batching across envs does not pay on
this machine; the planner then plans each env in turn.

Examples:
    python bench/bench_batched_envs.py                      # paper size, k = 2, 4
    python bench/bench_batched_envs.py --envs 2 --repeats 3 --threads 2
"""
from __future__ import annotations

import argparse
import os
import statistics
import time

import torch

from torchrl_pp.nets import NetConfig, PickPlaceNets


def time_forward(net, x, repeats: int) -> float:
    """Median wall seconds of ``net.reward(net.trunk(x))`` in inference mode."""
    out = []
    with torch.inference_mode():
        net.reward(net.trunk(x))  # warm-up: oneDNN picks its kernels for this shape
        for _ in range(repeats):
            t = time.perf_counter()
            net.reward(net.trunk(x))
            out.append(time.perf_counter() - t)
    return statistics.median(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--envs", type=int, nargs="+", default=[2, 4], help="envs batched together (compared with 1)")
    ap.add_argument("--bucket", type=int, default=9, help="rotations per bucket (37 rotations / 4 buckets)")
    ap.add_argument("--box", type=int, default=60, help="safe-cell box side of a bucket, in map cells")
    ap.add_argument("--width", type=float, default=1.0, help="net width multiplier")
    ap.add_argument("--repeats", type=int, default=5, help="timed runs per variant (median)")
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: all cores)")
    a = ap.parse_args(argv)
    if a.threads:
        torch.set_num_threads(a.threads)
    net = PickPlaceNets(NetConfig(width=a.width)).place.eval()
    side = net.stride * (a.box - 1) + net.window  # input pixels that cover a.box map cells
    one = torch.rand(a.bucket, net.in_channels, side, side).contiguous(memory_format=torch.channels_last)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, {os.cpu_count()} cores; "
          f"Place NN width {a.width}, bucket of {a.bucket} crops of {side}x{side} px")
    base = []
    rows = []
    for k in a.envs:
        many = one.repeat(k, 1, 1, 1).contiguous(memory_format=torch.channels_last)
        t1 = time_forward(net, one, a.repeats)  # interleaved with the batched run: same load for both
        tk = time_forward(net, many, a.repeats) / k
        base.append(t1)
        rows.append((k, t1, tk))
    print(f"baseline, one env per forward: {statistics.median(base) * 1e3:.0f} ms per env per bucket")
    for k, t1, tk in rows:
        print(f"{k} envs per forward: {tk * 1e3:.0f} ms per env per bucket vs {t1 * 1e3:.0f} ms one at a time "
              f"-> x{t1 / tk:.2f} speed-up")


if __name__ == "__main__":
    main()
