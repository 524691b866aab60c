"""Fig.-4 inference: rotation -> theta, pixel <-> metre, fast == dense, policy I/O, separated N=1."""
import math

import pytest
import torch
from tensordict import TensorDict
from torch import nn

from torchrl_pp import geometry as geo
from torchrl_pp.policy.inference import (PICK_PLACE_SCORE, PSI, XI, XI_P, GeometryOptions, PickPlacePolicy, PolicyOptions,
                                         gumbel_topk, jaws_inside_bin,
                                  safe_grasp_mask, safe_place_mask)
from torchrl_pp.keys import GOAL_IMAGE, GRASP_IMAGE, GRASP_POSE, GRASP_PRIMITIVE, PLACE_IMAGE, PLACE_POSE
from torchrl_pp.nets import MergeNet, NetConfig, PickPlaceNets

from test_nets import calibrated

IMG_KEYS = (GRASP_IMAGE, PLACE_IMAGE, GOAL_IMAGE)


def obs(size=110, batch=(), seed=0, scale=0.03):
    g = torch.Generator().manual_seed(seed)
    return TensorDict({k: torch.rand(*batch, 1, size, size, generator=g) * scale for k in IMG_KEYS}, batch)


class HandNet(nn.Module):
    """An FCNN whose response is known: trunk ``trunk`` then a fixed template as reward head."""

    window = 32

    def __init__(self, trunk, template, stride, emb=8):
        super().__init__()
        self.stride, self.trunk_window = stride, template.shape[-1]
        self.trunk = trunk
        self.reward = nn.Conv2d(1, 1, template.shape[-1], bias=False)
        self.reward.weight.data.copy_(template[None, None])
        self.embedding = nn.Conv2d(1, emb, template.shape[-1])

    def forward_maps(self, x):
        t = self.trunk(x)
        return self.reward(t), self.embedding(t)


class HandNets(nn.Module):
    def __init__(self, grasp, place):
        super().__init__()
        self.grasp, self.place, self.merge = grasp, place, MergeNet(NetConfig(embedding_size=8)).eval()


def bar_grasp_net():
    """Grasp net: 2x2 average pool (stride 2), then +1 on the window's centre column band and
    -1 elsewhere: the best grasp has a bar along the window's rows, i.e. along gripper y."""
    trunk = nn.Conv2d(1, 1, 2, stride=2, bias=False)
    trunk.weight.data.fill_(0.25)
    t = -torch.ones(16, 16)
    t[:, 7:9] = 1.0
    return HandNet(trunk, t * 20.0, 2)


def bump_place_net():
    """Place net: channel 0 (place-before) only; +1 on the window's centre 4x4, -0.1 elsewhere."""
    trunk = nn.Conv2d(2, 1, 1, bias=False)
    trunk.weight.data.zero_()
    trunk.weight.data[0, 0] = 1.0
    t = -0.1 * torch.ones(32, 32)
    t[14:18, 14:18] = 1.0
    return HandNet(trunk, t * 20.0, 1)


def bar_image(phi, centre, length=0.06, width=0.008, height=0.03, size=110):
    r, c = torch.meshgrid(torch.arange(size).float(), torch.arange(size).float(), indexing="ij")
    x, y = geo.pixel_to_metric(r, c, size=size)
    dx, dy = x - centre[0], y - centre[1]
    along = dx * math.cos(phi) + dy * math.sin(phi)
    across = -dx * math.sin(phi) + dy * math.cos(phi)
    return ((along.abs() <= length / 2) & (across.abs() <= width / 2)).float()[None] * height


def angle_mod_pi(a):
    return (a + math.pi / 2) % math.pi - math.pi / 2


@pytest.mark.parametrize("phi", [0.5, -1.0, 1.3])
def test_rotation_gives_theta_of_elongated_object(phi):
    centre = (0.015, -0.02)
    nets = HandNets(bar_grasp_net(), bump_place_net())
    policy = PickPlacePolicy(nets, options=PolicyOptions(rotations=37, num_proposals=1),
                             geometry=GeometryOptions(openings=(0.05,)), keep_maps=True)
    img = bar_image(phi, centre)
    td = policy(TensorDict({GRASP_IMAGE: img, PLACE_IMAGE: img, GOAL_IMAGE: img}, []))
    x, y, z, theta = td[GRASP_POSE].tolist()
    step = float(policy.angles[1] - policy.angles[0])
    # closing direction (gripper x) must be across the bar: gripper y along it
    assert abs(angle_mod_pi(theta - (phi - math.pi / 2))) <= step + 1e-6
    dx, dy = x - centre[0], y - centre[1]
    assert abs(-dx * math.sin(phi) + dy * math.cos(phi)) < 0.005  # on the bar's axis
    assert abs(dx * math.cos(phi) + dy * math.sin(phi)) < 0.03    # within the bar
    assert 0.004 <= z <= 0.03  # median height of the bar top minus the grasp offset


def test_place_pose_lands_on_a_known_spot():
    """Pixel -> metre through the whole policy: a bump at (x, y) is where the place goes."""
    nets = HandNets(bar_grasp_net(), bump_place_net())
    policy = PickPlacePolicy(nets, options=PolicyOptions(rotations=9, num_proposals=1),
                             geometry=GeometryOptions(openings=(0.05,)))
    target = (-0.03, 0.025)
    bump = bar_image(0.0, target, length=0.0125, width=0.0125, height=0.02)
    td = policy(TensorDict({GRASP_IMAGE: bar_image(0.3, (0, 0)), PLACE_IMAGE: bump, GOAL_IMAGE: bump}, []))
    x, y, z, _ = td[PLACE_POSE].tolist()
    assert math.hypot(x - target[0], y - target[1]) <= geo.PIXEL_SIZE * 1.01
    # place_height: the median of the 25 mm patch's valid pixels (the floor reads exactly 0, which is
    # no measurement) is the bump's 20 mm top, plus the 4 mm offset
    assert z == pytest.approx(0.02 + 0.004, abs=1e-6)


def half_bar_place_net():
    """Place net: channel 0 only; +1 on a block at the window's centre and on a bar from it to the
    window's right edge, -0.1 elsewhere: it scores an object without symmetry (a block with a
    tail) highest at one angle only."""
    trunk = nn.Conv2d(2, 1, 1, bias=False)
    trunk.weight.data.zero_()
    trunk.weight.data[0, 0] = 1.0
    t = -0.1 * torch.ones(32, 32)
    t[14:18, 14:18] = 1.0
    t[15:17, 18:26] = 1.0
    return HandNet(trunk, t * 20.0, 1)


def test_full_turn_place_angles_follow_an_object_without_symmetry_around_the_circle():
    """With ``place_rotations`` the place angle follows a one-sided object through every
    direction (a constant offset to it); the paper's half turn cannot, for half of them."""
    nets = HandNets(bar_grasp_net(), half_bar_place_net())
    grasp = bar_image(0.3, (0, 0))
    offsets = {}
    for place_rotations in (None, 72):
        policy = PickPlacePolicy(nets,
                                 options=PolicyOptions(rotations=37, place_rotations=place_rotations, num_proposals=1),
                                 geometry=GeometryOptions(openings=(0.05,)), keep_maps=True)
        assert policy.place_angles.numel() == (37 if place_rotations is None else 72)
        off = []
        for phi in (0.3, 1.2, 2.2, -2.6, -1.4):
            tail = (0.03 * math.cos(phi) / 2, 0.03 * math.sin(phi) / 2)  # from the block at (0, 0) towards phi
            img = torch.maximum(bar_image(phi, tail, length=0.03, width=0.006, height=0.02),
                                bar_image(0.0, (0, 0), length=0.0125, width=0.0125, height=0.02))
            td = policy(TensorDict({GRASP_IMAGE: grasp, PLACE_IMAGE: img, GOAL_IMAGE: img}, []))
            off.append(td[PLACE_POSE][3].item() - phi)
        offsets[place_rotations] = [(o + math.pi) % (2 * math.pi) - math.pi for o in off]
    full = offsets[72]
    step = 2 * math.pi / 72
    assert max(abs((o - full[0] + math.pi) % (2 * math.pi) - math.pi) for o in full) <= 2 * step
    half = offsets[None]
    far = [abs((o - full[0] + math.pi) % (2 * math.pi) - math.pi) for o in half]
    assert max(far) > math.pi / 2  # some directions the half turn can only meet the wrong way round


def test_pixel_metre_round_trip():
    g = torch.Generator().manual_seed(0)
    rows, cols = torch.rand(50, generator=g) * 109, torch.rand(50, generator=g) * 109
    x, y = geo.pixel_to_metric(rows, cols)
    r2, c2 = geo.metric_to_pixel(x, y)
    torch.testing.assert_close(r2, rows)
    torch.testing.assert_close(c2, cols)
    for stride, n in [(2, 40), (1, 79)]:
        a = geo.default_rotations(37)[torch.randint(37, (50,), generator=g)]
        r = torch.randint(n, (50,), generator=g).float()
        c = torch.randint(n, (50,), generator=g).float()
        pose = geo.cell_to_pose(a, r, c, stride=stride)
        back = geo.pose_to_cell(pose, stride=stride)
        torch.testing.assert_close(back, torch.stack([r, c], -1), atol=1e-4, rtol=0)
    # pixel (r, c) of an unrotated image is at the pixel_to_metric point: a 1-pixel dot
    img = torch.zeros(1, 1, 110, 110)
    img[0, 0, 20, 70] = 1.0
    x, y = geo.pixel_to_metric(torch.tensor(20.0), torch.tensor(70.0))
    w = geo.crop_windows(img, torch.stack([x, y, torch.tensor(0.0)])[None], size=2)
    assert float(w.sum()) == pytest.approx(1.0)


def test_safety_masks():
    a = geo.default_rotations(37)
    gm, pm = safe_grasp_mask(a), safe_place_mask(a)
    assert gm.shape == (37, 4, 40, 40) and pm.shape == (37, 79, 79)
    assert gm[:, 0].sum() > gm[:, 3].sum() > 0 and pm.any() and not pm.all()
    assert jaws_inside_bin(torch.tensor([0.0, 0.115, 0.0]), 0.025).item() is False  # jaw length sticks out in y
    assert jaws_inside_bin(torch.tensor([0.0, 0.1, math.pi / 2]), 0.025).item() is False  # opening along y


def test_gumbel_topk_distribution():
    """Sampling without replacement ∝ p: first draw frequencies match p."""
    logp = torch.log(torch.tensor([0.5, 0.3, 0.2, 0.0]))
    g = torch.Generator().manual_seed(0)
    first = torch.stack([gumbel_topk(logp, 2, generator=g)[0] for _ in range(4000)])
    freq = torch.bincount(first, minlength=4).float() / 4000
    torch.testing.assert_close(freq, torch.tensor([0.5, 0.3, 0.2, 0.0]), atol=0.03, rtol=0)
    assert len(gumbel_topk(logp, 10)) == 3  # never the -inf cell, never more than exist


def small_policy(nets, **kw):
    options = PolicyOptions(**{"rotations": 5, "num_proposals": 8, **{k: kw.pop(k) for k in PolicyOptions.field_names() if k in kw}})
    return PickPlacePolicy(nets, options=options, geometry=GeometryOptions(bin_half_size=0.08), **{"keep_maps": True, **kw})


@pytest.mark.parametrize("selection", ["greedy", "sample", "random"])
def test_fast_equals_dense(selection):
    torch.manual_seed(0)
    nets = calibrated(PickPlaceNets(NetConfig(width=0.25)))
    dense = small_policy(nets, fast=False, selection=selection)
    fast = small_policy(nets, fast=True, selection=selection)
    # unit-scale inputs: untrained nets give near-constant embeddings on 3 cm heights (ties)
    o = obs(64, seed=3, scale=1.0)
    outs = []
    for pol in (dense, fast):
        pol.generator = torch.Generator().manual_seed(7)
        outs.append((pol(o.clone()), pol.last[0]))
    (td_d, d), (td_f, f) = outs
    gm, pm = fast.masks(64)
    assert gm.any() and not gm.all() and pm.any() and not pm.all()
    torch.testing.assert_close(f["grasp_logits"][gm], d["grasp_logits"][gm], atol=2e-4, rtol=1e-4)
    torch.testing.assert_close(f["place_logits"][pm], d["place_logits"][pm], atol=2e-4, rtol=1e-4)
    assert torch.isneginf(f["grasp_logits"][~gm]).all() and torch.isneginf(d["place_logits"][~pm]).all()
    assert torch.equal(f["grasp_proposals"], d["grasp_proposals"])
    assert torch.equal(f["place_proposals"], d["place_proposals"])
    torch.testing.assert_close(f["merge_logits"], d["merge_logits"], atol=2e-4, rtol=1e-4)
    assert torch.equal(f["grasp_cell"], d["grasp_cell"]) and torch.equal(f["place_cell"], d["place_cell"])
    for k in (GRASP_POSE, GRASP_PRIMITIVE, PLACE_POSE, PICK_PLACE_SCORE):
        torch.testing.assert_close(td_f[k], td_d[k], atol=1e-5, rtol=1e-5)


def test_policy_io_batched_and_unbatched():
    nets = PickPlaceNets(NetConfig(width=0.25))
    nets.train()
    policy = PickPlacePolicy(nets, options=PolicyOptions(rotations=3, num_proposals=4))
    for batch in [(), (2,)]:
        td = policy(obs(110, batch))
        assert td[GRASP_POSE].shape == (*batch, 4) and td[GRASP_POSE].dtype == torch.float32
        assert td[PLACE_POSE].shape == (*batch, 4) and td[PLACE_POSE].dtype == torch.float32
        assert td[GRASP_PRIMITIVE].shape == batch and td[GRASP_PRIMITIVE].dtype == torch.int64
        for k in (PSI, XI_P, XI, PICK_PLACE_SCORE):
            assert td[k].shape == (*batch, 1) and td[k].dtype == torch.float32
            assert ((td[k] >= 0) & (td[k] <= 1)).all()
        torch.testing.assert_close(td[PICK_PLACE_SCORE], td[PSI] * td[XI])
        # chosen poses are safe: jaws in the bin at the chosen primitive's opening
        gp = td[GRASP_POSE].reshape(-1, 4)
        prim = td[GRASP_PRIMITIVE].reshape(-1)
        for p, k in zip(gp, prim):
            assert jaws_inside_bin(p, policy.openings[int(k)])
        assert jaws_inside_bin(td[PLACE_POSE].reshape(-1, 4), policy.place_opening).all()
    assert nets.training and nets.grasp.training  # the trainer's mode is restored
    assert set(policy.out_keys) >= {GRASP_POSE, GRASP_PRIMITIVE, PLACE_POSE}
    with pytest.raises(ValueError):
        policy.selection = "nope"
        policy(obs(110))


@pytest.mark.parametrize("exploration", ["random", "random_grasp", "random_place"])
def test_exploration_modes(exploration):
    nets = PickPlaceNets(NetConfig(width=0.25))
    policy = PickPlacePolicy(nets, options=PolicyOptions(rotations=3, num_proposals=4), exploration=exploration)
    seen = set()
    for s in range(4):
        policy.generator = torch.Generator().manual_seed(s)
        td = policy(obs(110))
        seen.add(tuple(td[GRASP_POSE].tolist()))
        assert jaws_inside_bin(td[GRASP_POSE], policy.openings[int(td[GRASP_PRIMITIVE])])
    assert len(seen) > 1
    if exploration == "random":
        assert torch.isnan(td[PSI]).all()


def test_separated_n1_is_best_grasp_and_best_place():
    torch.manual_seed(0)
    nets = calibrated(PickPlaceNets(NetConfig(width=0.25)))
    policy = small_policy(nets, num_proposals=1, selection="greedy")
    policy(obs(64, seed=5, scale=1.0))
    last = policy.last[0]
    gl, pl = last["grasp_logits"], last["place_logits"]
    assert last["grasp_proposals"].shape == (1, 4) and last["merge_logits"].shape == (1, 1)
    assert torch.equal(last["grasp_cell"], torch.stack(torch.unravel_index(gl.argmax(), gl.shape)))
    assert torch.equal(last["place_cell"], torch.stack(torch.unravel_index(pl.argmax(), pl.shape)))


def test_bfloat16_path_runs_close():
    torch.manual_seed(0)
    nets = calibrated(PickPlaceNets(NetConfig(width=0.25)))
    f32 = small_policy(nets, fast=True)
    bf = small_policy(nets, fast=True, precision="bfloat16")
    o = obs(64, seed=1)
    f32(o.clone())
    bf(o.clone())
    gm, _ = f32.masks(64)
    a, b = f32.last[0]["grasp_logits"][gm], bf.last[0]["grasp_logits"][gm]
    assert b.dtype == torch.float32 and torch.isfinite(b).all()
    assert (a - b).abs().max() < 0.1 * a.abs().max() + 0.05


def test_pictures(tmp_path):
    """Fig.-6 heatmap: a map that is high at one cell shows its peak at that cell's pose; the
    composite picture is a uint8 RGB array and saves as PNG."""
    from torchrl_pp.record.pictures import inference_picture, rotation_averaged_map, save_png
    angles = torch.tensor([0.0, 0.6])
    logits = torch.full((2, 79, 79), -10.0)
    pose = torch.tensor([0.02, -0.03])
    for a in range(2):  # the cell of that pose in each rotated frame
        r, c = geo.pose_to_cell(torch.cat([pose, angles[a:a + 1]]), stride=1).round().long().tolist()
        logits[a, r, c] = 10.0
    heat = rotation_averaged_map(logits, angles, stride=1)
    r, c = divmod(int(torch.nan_to_num(heat, -1.0).argmax()), 110)
    x, y = geo.pixel_to_metric(torch.tensor(float(r)), torch.tensor(float(c)))
    assert math.hypot(float(x) - 0.02, float(y) + 0.03) < 2 * geo.PIXEL_SIZE

    nets = HandNets(bar_grasp_net(), bump_place_net())
    policy = PickPlacePolicy(nets, options=PolicyOptions(rotations=9, num_proposals=10),
                             geometry=GeometryOptions(openings=(0.05,)), keep_maps=True)
    g, p = bar_image(0.5, (0.01, 0.0)), bar_image(0.0, (-0.03, 0.02), length=0.0125, width=0.0125)
    td = policy(TensorDict({GRASP_IMAGE: g, PLACE_IMAGE: p, GOAL_IMAGE: p}, []))
    pic = inference_picture(policy.last[0], g, p, p, policy=policy, scale=2)
    assert pic.dtype.name == "uint8" and pic.ndim == 3 and pic.shape[0] == 220 and pic.shape[2] == 3
    assert (tmp_path / "x.png").exists() is False
    save_png(tmp_path / "x.png", pic)
    assert (tmp_path / "x.png").stat().st_size > 1000


def test_collector_runs_the_policy():
    """The policy drives a TorchRL Collector on an env with the documented keys."""
    from torchrl.collectors import Collector
    from torchrl.data import Bounded, Categorical, Composite, Unbounded
    from torchrl.envs import EnvBase

    class ToyEnv(EnvBase):
        def __init__(self):
            super().__init__(batch_size=())
            img = Unbounded(shape=(1, 110, 110))
            self.observation_spec = Composite({k: img.clone() for k in IMG_KEYS})
            self.action_spec = Composite(action=Composite(
                grasp_pose=Bounded(-1.0, 1.0, shape=(4,)), grasp_primitive=Categorical(4, shape=()),
                place_pose=Bounded(-1.0, 1.0, shape=(4,))))
            self.reward_spec = Unbounded(shape=(1,))

        def _obs(self):
            g = torch.Generator().manual_seed(0)
            return {k: torch.rand(1, 110, 110, generator=g) * 0.03 for k in IMG_KEYS}

        def _reset(self, td):
            return TensorDict(self._obs(), [])

        def _step(self, td):
            out = TensorDict(self._obs(), [])
            out["reward"] = torch.ones(1)
            out["done"] = torch.zeros(1, dtype=torch.bool)
            out["terminated"] = torch.zeros(1, dtype=torch.bool)
            return out

        def _set_seed(self, seed):
            return seed

    policy = PickPlacePolicy(PickPlaceNets(NetConfig(width=0.25)),
                             options=PolicyOptions(rotations=3, num_proposals=4))
    collector = Collector(ToyEnv(), policy, frames_per_batch=2, total_frames=2, auto_register_policy_transforms=False)
    batch = next(iter(collector))
    collector.shutdown()
    assert batch[GRASP_POSE].shape == (2, 4) and batch[PICK_PLACE_SCORE].shape == (2, 1)


def _fast_follows(update, *, min_change: float) -> None:
    """Plan once with the fast path, change the weights with ``update(nets)``, plan again: the
    maps must have moved and still equal the dense path's (no stale folded copies)."""
    torch.manual_seed(0)
    nets = calibrated(PickPlaceNets(NetConfig(width=0.25)))
    fast, dense = small_policy(nets, fast=True), small_policy(nets, fast=False)
    o = obs(64, seed=2, scale=1.0)
    fast(o.clone())
    before = fast.last[0]["place_logits"].clone()
    update(nets)
    fast(o.clone())
    dense(o.clone())
    gm, pm = fast.masks(64)
    got, ref = fast.last[0]["place_logits"][pm], dense.last[0]["place_logits"][pm]
    assert (got - before[pm]).abs().max() > min_change  # the update changed the maps...
    torch.testing.assert_close(got, ref, atol=1e-5 * float(ref.abs().max()), rtol=1e-4)  # ...and fast follows


def test_fast_path_follows_weight_updates():
    """The folded copies are rebuilt after an optimiser step."""
    def sgd_step(nets):
        opt = torch.optim.SGD(nets.parameters(), lr=0.1)
        nets.train()
        w = torch.rand(4, 1, 32, 32)
        (nets.place(w, w)[0].sum() + nets.grasp(w)[0].sum()).backward()
        opt.step()

    _fast_follows(sgd_step, min_change=1.0)


def test_fast_path_follows_weights_written_through_data():
    """Weights written through ``.data`` (as a collector worker receives them) move no version
    counter; the folded copies must still be rebuilt, else the worker plans with old weights."""
    def data_copy(nets):
        with torch.no_grad():
            for p in nets.place.parameters():
                p.data.copy_(p.data * 1.5 + 0.01)

    _fast_follows(data_copy, min_change=1e-3)


def test_rerank_scores_the_best_pairs_on_the_windows_of_their_poses():
    """The Window Match NN sees, for a re-ranked pair, exactly the training windows of its poses
    (crop_windows at the grasp and place pose), and with one pair re-ranked nothing changes."""
    torch.manual_seed(0)
    nets = calibrated(PickPlaceNets(NetConfig(width=0.25, window_match=True)))
    o = obs(64, seed=3, scale=1.0)
    plain = small_policy(nets, generator=torch.Generator().manual_seed(7))
    td0 = plain(o.clone())
    one = small_policy(nets, rerank_top=1, generator=torch.Generator().manual_seed(7))
    td1 = one(o.clone())
    for k in (GRASP_POSE, GRASP_PRIMITIVE, PLACE_POSE):
        assert torch.equal(td0[k], td1[k])

    # A Window Match NN that prefers one pair among the 64: re-ranking all of them takes it.
    many = small_policy(nets, rerank_top=64, generator=torch.Generator().manual_seed(7))
    td = many(o.clone())
    last = many.last[0]
    pose_g, pose_p = td[GRASP_POSE][[0, 1, 3]], td[PLACE_POSE][[0, 1, 3]]
    windows = [geo.crop_windows(o[k][None], p[None])[0] for k, p in
               ((GRASP_IMAGE, pose_g), (PLACE_IMAGE, pose_p), (GOAL_IMAGE, pose_p))]
    nets.eval()
    with torch.no_grad():
        xi_w = torch.sigmoid(nets.match(*[w[None] for w in windows]))[0]
        torch.testing.assert_close(last["xi_w"], xi_w, atol=1e-4, rtol=1e-4)
        # every re-ranked pair: none scores higher under log psi + log xi_w
        gp = many.cell_poses(last["grasp_proposals"], grasp=True, size=64)
        pp = many.cell_poses(last["place_proposals"], grasp=False, size=64)
        psi = torch.nn.functional.logsigmoid(last["grasp_logits"][tuple(last["grasp_proposals"].T)])
        best = -math.inf
        for i in range(gp.shape[0]):
            gw = geo.crop_windows(o[GRASP_IMAGE][None], gp[i:i + 1])
            for j in range(pp.shape[0]):
                pw = geo.crop_windows(o[PLACE_IMAGE][None], pp[j:j + 1])
                tw = geo.crop_windows(o[GOAL_IMAGE][None], pp[j:j + 1])
                best = max(best, float(psi[i] + torch.nn.functional.logsigmoid(nets.match(gw, pw, tw))[0, 0]))
    chosen = float(torch.log(td[PSI])[0] + torch.log(last["xi_w"])[0])
    assert chosen == pytest.approx(best, abs=1e-3)
    with pytest.raises(ValueError, match="Window Match NN"):
        small_policy(PickPlaceNets(NetConfig(width=0.25)), rerank_top=4)


def test_after_a_failed_grasp_the_next_grasp_keeps_away_from_it():
    """avoid_failed_grasp: a failed grasp's spot is left out of the next choice, and so is one the cell set back
    (``grasp_rejected``); a success, or forget(), avoids nothing."""
    import torch
    from tensordict import TensorDict

    from torchrl_pp import keys as K
    from torchrl_pp.nets import NetConfig, PickPlaceNets
    from torchrl_pp.policy.inference import PickPlacePolicy, PolicyOptions

    torch.manual_seed(0)
    nets = PickPlaceNets(NetConfig(width=0.25)).eval()
    policy = PickPlacePolicy(nets, options=PolicyOptions(rotations=3, num_proposals=1,  # separated: the best cell
                                                         avoid_failed_grasp=0.02))
    images = {k: torch.rand(1, 110, 110) * 0.02 for k in (K.GRASP_IMAGE, K.PLACE_IMAGE, K.GOAL_IMAGE)}

    def grasp(success, rejected=None):
        td = TensorDict(dict(images, **({} if success is None else {K.GRASP_SUCCESS: torch.tensor([success])})), [])
        if rejected is not None:
            td.set(K.GRASP_REJECTED, torch.tensor([rejected]))
        return policy(td).get(K.GRASP_POSE)[:2].clone()

    first = grasp(None)
    assert torch.equal(grasp(True), first)  # it succeeded: the same picture, the same grasp
    away = grasp(False)  # the last grasp (the same spot) failed
    assert torch.linalg.norm(away - first) >= 0.02
    policy.forget()
    assert torch.equal(grasp(False), first)  # a new scene: nothing remembered to avoid
    policy.forget()
    assert torch.equal(grasp(True, rejected=False), first)
    assert torch.linalg.norm(grasp(True, rejected=True) - first) >= 0.02  # grasped, but another object: set back
    # avoid_memory: the failed grasps since the last success, not only the last one, are kept away from
    policy = PickPlacePolicy(nets,
                             options=PolicyOptions(rotations=3, num_proposals=1, avoid_failed_grasp=0.02, avoid_memory=3))
    spots = [grasp(None)] + [grasp(False) for _ in range(3)]
    assert all(torch.linalg.norm(spots[i] - spots[j]) >= 0.02 for i in range(4) for j in range(i))
    assert torch.equal(grasp(True), spots[0])  # after a success: nothing avoided, the best cell again
    with pytest.raises(ValueError, match="avoid_memory"):
        PickPlacePolicy(nets, options=PolicyOptions(rotations=3, avoid_failed_grasp=0.02, avoid_memory=0))
    with pytest.raises(ValueError, match="avoid_failed_grasp"):
        PickPlacePolicy(nets, options=PolicyOptions(rotations=3, avoid_failed_grasp=-1.0))


def test_goal_prior_keeps_the_grasps_near_the_goals_object_and_gives_way_after_a_failure():
    """goal_prior: the grasps lie near the best match of the goal's object in the grasp image; after a failed
    grasp there (avoid_failed_grasp remembers it) near the next match; never in exploration."""
    from torchrl_pp import keys as K

    torch.manual_seed(0)
    nets = PickPlaceNets(NetConfig(width=0.25)).eval()
    g, p = torch.zeros(1, 110, 110), torch.zeros(1, 110, 110)
    goal = p.clone()
    goal[0, 50:60, 50:62] = 0.03                      # the goal adds a 30 mm block, 10 x 12 px
    g[0, 20:30, 70:82] = 0.03                         # the same block in the grasp bin, top right ...
    g[0, 78:90, 15:25] = 0.03                         # ... a second one, turned, bottom left
    g[0, 70:95, 60:90] = 0.05                         # and a taller object elsewhere
    spots = [geo.pixel_to_metric(24.5, 75.5), geo.pixel_to_metric(83.5, 19.5)]
    images = {K.GRASP_IMAGE: g, K.PLACE_IMAGE: p, K.GOAL_IMAGE: goal}
    policy = PickPlacePolicy(nets,
                             options=PolicyOptions(rotations=3, num_proposals=8, goal_prior=0.02, avoid_failed_grasp=0.015),
                             keep_maps=True)

    def grasp(success=None):
        td = TensorDict(dict(images, **({} if success is None else {K.GRASP_SUCCESS: torch.tensor([success])})), [])
        return policy(td).get(K.GRASP_POSE)[:2], policy.last[0]["goal_match"]

    def dist(a, b):
        return math.hypot(float(a[0]) - float(b[0]), float(a[1]) - float(b[1]))

    xy, match = grasp()
    assert min(dist(match, s) for s in spots) < 0.005 and dist(xy, match) < 0.02
    first = min(range(2), key=lambda i: dist(match, spots[i]))
    xy2, match2 = grasp(False)  # it failed there: the other block
    assert dist(match2, spots[1 - first]) < 0.005 and dist(xy2, match2) < 0.02
    policy.exploration = "random_grasp"  # exploration draws its grasps without the prior
    assert "goal_match" not in policy(TensorDict(images, [])) and policy.last[0].get("goal_match") is None
    with pytest.raises(ValueError, match="goal_prior"):
        PickPlacePolicy(nets, options=PolicyOptions(rotations=3, goal_prior=-0.01))
