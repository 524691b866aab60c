"""Inference cost per pick-and-place action: dense (the paper's recipe) vs the exact fast path.

Prints, in one run and on the same random observation: seconds per action (median of
interleaved runs, wall and process CPU time) for dense
float32, fast float32 and (optionally) fast bfloat16, their ratio, the FLOP count of each
(``torch.utils.flop_counter``), and whether the fast paths choose the same action as
dense on ``--trials`` random observations with identical RNG seeds.

Untrained (random) nets make nearly flat maps, which is the hardest case for agreement:
near-ties everywhere. Numbers depend on what else runs on the CPU.

Examples:
    python bench/bench_inference.py                       # paper size: 37 x 110 x 110, N=200
    python bench/bench_inference.py --rotations 9 --proposals 50 --repeats 1 --trials 2
    python bench/bench_inference.py --place-rotations 81     # also the fast path with full-turn place angles
    python bench/bench_inference.py --rerank-top 200         # also the fast path re-ranking with a Window Match NN
    python bench/bench_inference.py --align-place            # also the fast path with the place alignment (ours)
"""
from __future__ import annotations

import argparse
import os
import time

import torch
from torch.utils.flop_counter import FlopCounterMode

from torchrl_pp.nets import NetConfig, PickPlaceNets
from torchrl_pp.policy.inference import GeometryOptions, PickPlacePolicy, PolicyOptions


def observation(size: int, channels: int, seed: int):
    """A cluttered-looking random heightmap triple (boxes of random height on a floor)."""
    g = torch.Generator().manual_seed(seed)
    imgs = []
    for _ in range(3):
        img = torch.zeros(channels, size, size)
        for _ in range(12):
            r, c = torch.randint(10, size - 20, (2,), generator=g).tolist()
            h, w = torch.randint(4, 14, (2,), generator=g).tolist()
            img[0, r:r + h, c:c + w] = 0.005 + 0.03 * torch.rand((), generator=g)
        imgs.append(img)
    return imgs


def time_plan(policy, imgs):
    """(wall, process CPU) seconds of one action; CPU time is the steadier number on a shared box."""
    t0, c0 = time.perf_counter(), time.process_time()
    policy.plan(*imgs)
    return time.perf_counter() - t0, time.process_time() - c0


def calibrate_batchnorm(nets, imgs, seed=0):
    """BatchNorm running statistics from windows of the observations, as training would set
    them. Without this an untrained net is nearly constant on 3 cm heightmaps (activations
    shrink layer by layer), every proposal ties and the same-action check means nothing."""
    from torchrl_pp.geometry import crop_windows
    g = torch.Generator().manual_seed(seed)
    for m in nets.modules():
        if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
            m.momentum = None
    nets.train()
    with torch.no_grad():
        for img in imgs:
            poses = torch.cat([(torch.rand(64, 2, generator=g) - 0.5) * 0.2, torch.rand(64, 1, generator=g) * 3], 1)
            w = crop_windows(img[None].expand(64, *img.shape), poses)
            _, zg = nets.grasp(w)
            _, zp = nets.place(w, w.roll(1, 0))
            nets.merge(zg, zp.roll(1, 0))
            if nets.match is not None:
                nets.match(w, w.roll(1, 0), w.roll(2, 0))
    return nets.eval()


def flops(policy, imgs) -> float:
    with torch.inference_mode(), FlopCounterMode(display=False) as fc:
        policy.plan(*imgs)
    return fc.get_total_flops()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rotations", type=int, default=37)
    ap.add_argument("--size", type=int, default=110, help="canvas side in pixels")
    ap.add_argument("--proposals", type=int, default=200)
    ap.add_argument("--primitives", type=int, default=4)
    ap.add_argument("--channels", type=int, default=1, help="channels per image (1 depth, 4 RGBD)")
    ap.add_argument("--width", type=float, default=1.0, help="net width multiplier")
    ap.add_argument("--repeats", type=int, default=3, help="interleaved timed runs per variant (median)")
    ap.add_argument("--trials", type=int, default=3, help="observations for the same-action check")
    ap.add_argument("--no-bf16", action="store_true", help="skip the bfloat16 fast path")
    ap.add_argument("--place-rotations", type=int, default=0,
                    help="also time the fast path with this many place angles over the full turn (0: no)")
    ap.add_argument("--rerank-top", type=int, default=0,
                    help="also time the fast path re-ranking this many pairs with a Window Match NN (0: no)")
    ap.add_argument("--align-place", action="store_true",
                    help="also time the fast path followed by the place alignment (torchrl_pp.policy.place_alignment)")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--png", default=None, help="also save the fast plan's picture (heatmaps, proposals, action)")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    nets = PickPlaceNets(NetConfig(in_channels=args.channels, primitives=args.primitives, width=args.width,
                                   window_match=args.rerank_top > 0))
    openings = (0.025, 0.05, 0.07, 0.086)[: args.primitives] if args.primitives <= 4 else \
        tuple(0.02 + 0.07 * i / (args.primitives - 1) for i in range(args.primitives))
    options, geometry = PolicyOptions(rotations=args.rotations, num_proposals=args.proposals), GeometryOptions(openings=openings)
    variants = {"dense fp32": dict(fast=False), "fast fp32": dict(fast=True)}
    if not args.no_bf16:
        variants["fast bf16"] = dict(fast=True, precision="bfloat16")
    if args.place_rotations:  # timed beside the others; it plans other places, so no same-action check
        variants[f"fast fp32, {args.place_rotations} place angles"] = dict(fast=True, options=options.replace(place_rotations=args.place_rotations))
    if args.rerank_top:  # the same proposals, another choice among them: no same-action check either
        variants[f"fast fp32, re-rank {args.rerank_top}"] = dict(fast=True, options=options.replace(rerank_top=args.rerank_top))
    if args.align_place:  # the same choice, its place then moved: no same-action check
        variants["fast fp32, aligned"] = dict(fast=True, options=options.replace(align_place=True))
    policies = {k: PickPlacePolicy(nets, **{"options": options, "geometry": geometry, **v}) for k, v in variants.items()}
    imgs = observation(args.size, args.channels, args.seed)
    calibrate_batchnorm(nets, imgs)

    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, rotations {args.rotations}, "
          f"canvas {args.size}, N {args.proposals}, primitives {args.primitives}, width {args.width}")
    # Interleaved repeats, median per variant: the CPU is shared, and load that comes and
    # goes then hits every variant alike instead of whichever ran at the wrong moment.
    for pol in policies.values():
        pol.plan(*imgs)  # warm-up: oneDNN primitives for each shape, mask cache, BN folding
    times = {k: [] for k in policies}
    for _ in range(args.repeats):
        for name, pol in policies.items():
            times[name].append(time_plan(pol, imgs))
    res = {}
    for name, pol in policies.items():
        wall = sorted(t for t, _ in times[name])[len(times[name]) // 2]
        cpu = sorted(c for _, c in times[name])[len(times[name]) // 2]
        res[name] = ((wall, cpu), flops(pol, imgs))
    (base_t, base_c), base_f = res["dense fp32"]
    for name, ((t, c), f) in res.items():
        print(f"{name:11s}: {t:7.3f} s/action (CPU {c:6.2f} s)  {f / 1e9:6.1f} GFLOP  "
              f"speed-up x{base_t / t:5.1f} (CPU x{base_c / c:4.1f})  {f / t / 1e9:5.1f} GFLOP/s")

    # Same action as dense, same RNG seed, on --trials observations and selection functions.
    same = {k: 0 for k in policies
            if k != "dense fp32" and "place angles" not in k and "re-rank" not in k and "aligned" not in k}
    err = {k: [] for k in same}
    n = 0
    for trial in range(args.trials):
        obs = observation(args.size, args.channels, 1000 + trial)
        for sel in ("greedy", "sample"):
            acts, maps = {}, {}
            for name, pol in policies.items():
                pol.selection = sel
                pol.generator = torch.Generator().manual_seed(trial)
                pol.keep_maps = True
                p = pol.plan(*obs)
                acts[name] = (tuple(p["grasp_cell"].tolist()), tuple(p["place_cell"].tolist()))
                maps[name] = (p["grasp_logits"], p["place_logits"])
            n += 1
            for k in same:
                same[k] += acts[k] == acts["dense fp32"]
                for m, ref in zip(maps[k], maps["dense fp32"]):
                    ok = torch.isfinite(ref)
                    err[k].append(float((torch.sigmoid(m[ok]) - torch.sigmoid(ref[ok])).abs().max()))
    for k, v in same.items():
        if not n:
            break
        print(f"{k}: same action as dense in {v}/{n} (observation, selection) cases; "
              f"max |sigmoid map - dense| {max(err[k]):.2e}")
    print(f"load average at the end: {os.getloadavg()}")
    if args.png:
        from torchrl_pp.record.pictures import inference_picture, save_png
        pol = policies["fast fp32"]
        pol.keep_maps, pol.num_proposals = True, min(80, args.proposals)  # Fig. 6 shows N=80
        print("picture:", save_png(args.png, inference_picture(pol.plan(*imgs), *imgs, policy=pol)))


if __name__ == "__main__":
    main()
