"""What the paper fixes, pinned (Berscheid et al., RA-L 2020, §III-C/D, §IV, Fig. 3 and 4).

The nets at full width (``PickPlaceNets()``): the Grasp and Place NN are fully convolutional with a
trunk shared by a reward and an embedding branch, the Merge NN is a three-layer dense net on
``z_g - z_p``; embeddings of 48; ``32 x 32`` training windows and ``110 x 110`` inference images;
37 rotations and four grasp primitives (236,800 grasps); ``N = 200`` proposals drawn without
replacement with ``p ∝ psi^alpha``, ``alpha = 6``. The layer widths are the authors' implementation's,
which the paper refers to for its details; ``torchrl_pp/nets/networks.py`` states them.
"""
import inspect
import math

import pytest
import torch
import torch.nn.functional as F
from tensordict import TensorDict
from torch import nn

from torchrl_pp import geometry as geo
from torchrl_pp.keys import GOAL_IMAGE, GRASP_IMAGE, PLACE_IMAGE
from torchrl_pp.nets import MergeNet, NetConfig, PickPlaceNets
from torchrl_pp.policy.inference import GeometryOptions, PickPlacePolicy, PolicyOptions


def conv_layers(branch: nn.Module) -> list:
    """``(in, out, kernel, stride)`` of each convolution of a branch, in order."""
    return [(m.in_channels, m.out_channels, m.kernel_size[0], m.stride[0])
            for m in branch.modules() if isinstance(m, nn.Conv2d)]


def chain(cin: int, spec) -> list:
    """``(in, out, kernel, stride)`` from ``out`` or ``(out, kernel, stride)`` items, each fed by the last."""
    layers = []
    for s in spec:
        cout, k, st = (s, 3, 1) if isinstance(s, int) else s
        layers.append((cin, cout, k, st))
        cin = cout
    return layers


@pytest.fixture(scope="module")
def nets():
    return PickPlaceNets().eval()


def test_the_paper_defaults_of_the_net_config():
    cfg = NetConfig()
    assert cfg.width == 1.0 and cfg.embedding_size == 48 and cfg.primitives == 4 and cfg.in_channels == 1
    assert tuple(cfg.merge_hidden) == (128, 128, 64) and cfg.merge_input == "difference"
    assert not cfg.window_match  # the Window Match NN is ours, off in the paper's nets


def test_grasp_nn_layer_widths(nets):
    g = nets.grasp
    assert conv_layers(g.trunk) == chain(1, [32, (32, 3, 2), 32])
    assert conv_layers(g.reward) == chain(32, [48, 48, 64, 64, 64, (48, 2, 1), (4, 1, 1)])  # psi: one per primitive
    assert conv_layers(g.embedding) == chain(32, [64, 64, 96, 96, 128, (128, 2, 1), (48, 1, 1)])  # z_g
    assert g.stride == 2 and g.window == 32


def test_place_nn_layer_widths(nets):
    p = nets.place
    assert conv_layers(p.trunk) == chain(2, [32] * 6)  # place-before and goal (or result) stacked
    assert conv_layers(p.reward) == chain(32, [32, 32] + [48] * 6 + [64, (48, 2, 1), (1, 1, 1)])  # xi_p
    assert conv_layers(p.embedding) == chain(32, [48, 48, 64, 64, 64, 64, 96, 96, 128, (128, 2, 1), (48, 1, 1)])  # z_p
    assert p.stride == 1 and p.window == 32


def test_the_fcnn_blocks_are_valid_conv_leaky_relu_batchnorm_dropout(nets):
    """Every hidden layer of both FCNNs is the authors' block; only the two heads are bare 1x1 convs."""
    for net in (nets.grasp, nets.place):
        for branch, dropout in ((net.trunk, 0.35), (net.reward, 0.5), (net.embedding, 0.35)):
            blocks = [m for m in branch if isinstance(m, nn.Sequential)]
            assert blocks, branch
            for b in blocks:
                conv, act, bn, drop = b
                assert isinstance(conv, nn.Conv2d) and conv.padding == (0, 0)  # valid convolutions
                assert isinstance(act, nn.LeakyReLU) and act.negative_slope == pytest.approx(0.3)
                assert isinstance(bn, nn.BatchNorm2d) and bn.num_features == conv.out_channels
                assert isinstance(drop, nn.Dropout) and drop.p == pytest.approx(dropout)
        for head in (net.reward[-1], net.embedding[-1]):
            assert isinstance(head, nn.Conv2d) and head.kernel_size == (1, 1)


def test_merge_nn_is_three_dense_layers_128_128_64_to_one_logit(nets):
    dense = [(m.in_features, m.out_features) for m in nets.merge.modules() if isinstance(m, nn.Linear)]
    assert dense == [(48, 128), (128, 128), (128, 64), (64, 1)]
    assert not any(isinstance(m, nn.Conv2d) for m in nets.merge.modules())  # non-convolutional
    assert [m.p for m in nets.merge.modules() if isinstance(m, nn.Dropout)] == pytest.approx([0.2] * 3)


def test_merge_nn_sees_only_the_difference_of_the_embeddings(nets):
    """The paper's Merge NN is fed ``z_g - z_p``: a shift of both embeddings changes nothing, a shift of one does."""
    g = torch.Generator().manual_seed(0)
    zg, zp, shift = (torch.randn(6, 48, generator=g) for _ in range(3))
    with torch.no_grad():
        xi = nets.merge(zg, zp)
        torch.testing.assert_close(nets.merge(zg + shift, zp + shift), xi, atol=1e-5, rtol=1e-5)
        assert not torch.allclose(nets.merge(zg + shift, zp), xi, atol=1e-3)


def test_windows_of_32_give_one_action_and_the_110_canvas_the_dense_maps(nets):
    assert geo.WINDOW == 32 and geo.CANVAS == 110
    assert geo.PIXEL_SIZE * geo.WINDOW == pytest.approx(0.10)  # a window is 10 cm of the bin
    # "an effective translational resolution of around 3 mm for place and 6 mm for grasp actions"
    assert round(geo.PIXEL_SIZE * nets.place.stride * 1000) == 3 and round(geo.PIXEL_SIZE * nets.grasp.stride * 1000) == 6
    with torch.no_grad():
        psi, zg = nets.grasp(torch.rand(3, 1, 32, 32))
        xi_p, zp = nets.place(torch.rand(3, 1, 32, 32), torch.rand(3, 1, 32, 32))
        assert psi.shape == (3, 4) and zg.shape == (3, 48) and xi_p.shape == (3, 1) and zp.shape == (3, 48)
        assert nets.merge(zg, zp).shape == (3, 1)
        r, e = nets.grasp.forward_maps(torch.rand(1, 1, 110, 110))
        assert r.shape == (1, 4, 40, 40) and e.shape == (1, 48, 40, 40)
        r, e = nets.place.forward_maps(torch.rand(1, 2, 110, 110))
        assert r.shape == (1, 1, 79, 79) and e.shape == (1, 48, 79, 79)
    with pytest.raises(ValueError, match="32x32 windows"):
        nets.grasp(torch.rand(1, 1, 33, 33))


def test_the_policy_defaults_are_the_papers():
    """37 rotations, N = 200 proposals each, alpha = 6, greedy selection by psi * xi; 236,800 grasps."""
    defaults = {k: p.default for k, p in inspect.signature(PolicyOptions).parameters.items()}
    assert defaults["rotations"] == 37 and defaults["num_proposals"] == 200
    assert defaults["alpha"] == 6.0 and defaults["selection"] == "greedy"
    policy = PickPlacePolicy(PickPlaceNets(NetConfig(width=0.25)))
    assert policy.alpha == 6.0 and policy.num_proposals == 200 and policy.angles.numel() == 37
    assert torch.equal(policy.place_angles, policy.angles)  # the place turns over the grasp's half turn
    assert len(policy.openings) == 4
    grasps, places = policy.masks(geo.CANVAS)
    assert grasps.shape == (37, 4, 40, 40) and grasps.numel() == 236_800  # the paper's grasp action space (§IV)
    # The paper counts 236,800 places too (37 x 80 x 80); valid 32-pixel windows on the 110-pixel canvas
    # give 79 x 79 cells, one row and one column fewer.
    assert places.shape == (37, 79, 79)
    span = float(policy.angles[-1] - policy.angles[0])
    assert span < math.pi and float(policy.angles.diff().std()) < 1e-6  # evenly over a half turn


class RampGrasp(nn.Module):
    """A Grasp FCNN whose psi logit is known: ``gain`` x the window's mean height, minus ``offset``.

    A 2x2 average pool (stride 2) as trunk, a constant ``16 x 16`` kernel as reward head: on a height
    ramp its logits spread over several units, so that ``psi^1``, ``psi^3`` and ``psi^6`` differ clearly.
    """

    window, stride, trunk_window = 32, 2, 16

    def __init__(self, gain: float = 300.0, offset: float = 8.0):
        super().__init__()
        self.trunk = nn.Conv2d(1, 1, 2, stride=2, bias=False)
        self.trunk.weight.data.fill_(0.25)
        self.reward = nn.Conv2d(1, 1, 16)
        self.reward.weight.data.fill_(gain / 256)
        self.reward.bias.data.fill_(-offset)
        self.embedding = nn.Conv2d(1, 8, 16)

    def forward_maps(self, x):
        t = self.trunk(x)
        return self.reward(t), self.embedding(t)


class WindowPlace(nn.Module):
    """A Place FCNN of one ``32 x 32`` conv on the stacked pair, then ``1 x 1`` heads."""

    window, stride, trunk_window = 32, 1, 1

    def __init__(self):
        super().__init__()
        self.trunk = nn.Conv2d(2, 1, 32)
        self.reward = nn.Conv2d(1, 1, 1)
        self.embedding = nn.Conv2d(1, 8, 1)

    def forward_maps(self, x):
        t = self.trunk(x)
        return self.reward(t), self.embedding(t)


class RampNets(nn.Module):
    def __init__(self):
        super().__init__()
        torch.manual_seed(0)
        self.grasp, self.place = RampGrasp(), WindowPlace()
        self.merge = MergeNet(NetConfig(embedding_size=8)).eval()


def ramp_images(size: int = geo.CANVAS) -> TensorDict:
    """Heights rising along the grasp image's columns (0 to 45 mm); a bumpy place and goal image."""
    cols = torch.arange(size, dtype=torch.float32)
    ramp = (0.045 * cols / (size - 1)).expand(1, size, size).contiguous()
    g = torch.Generator().manual_seed(0)
    place = torch.rand(1, size, size, generator=g) * 0.03
    return TensorDict({GRASP_IMAGE: ramp, PLACE_IMAGE: place, GOAL_IMAGE: place.flip(-1)}, [])


@pytest.mark.parametrize("alpha", [None, 3.0])
def test_the_policy_samples_its_proposals_from_alpha_log_psi_and_alpha_log_xi_p(alpha, monkeypatch):
    """The policy draws ``N`` grasps from ``alpha * log psi`` and ``N`` places from ``alpha * log xi_p``
    (unsafe cells excluded), with its own generator; ``alpha`` is 6 unless given."""
    import torchrl_pp.policy.inference as inference

    calls, sample = [], inference.gumbel_topk

    def recorded(logp, k, *, generator=None, noise=True):
        calls.append((logp.clone(), k, generator, noise))
        return sample(logp, k, generator=generator, noise=noise)

    monkeypatch.setattr(inference, "gumbel_topk", recorded)
    gen = torch.Generator().manual_seed(0)
    kw = {} if alpha is None else {"alpha": alpha}
    policy = PickPlacePolicy(RampNets(), options=PolicyOptions(rotations=3, num_proposals=50, **kw),
                             geometry=GeometryOptions(openings=(0.05,)), keep_maps=True, generator=gen)
    policy(ramp_images())
    maps = policy.last[0]
    (g_lp, g_k, g_gen, g_noise), (p_lp, p_k, p_gen, p_noise) = calls
    a = 6.0 if alpha is None else alpha
    for lp, logits in ((g_lp, maps["grasp_logits"]), (p_lp, maps["place_logits"])):
        ok = torch.isfinite(logits.flatten())
        assert ok.any() and not ok.all()
        assert torch.isneginf(lp[~ok]).all()
        torch.testing.assert_close(lp[ok], a * F.logsigmoid(logits.flatten()[ok]))
    assert g_k == p_k == 50 and g_gen is gen and p_gen is gen and g_noise and p_noise


def test_proposals_are_drawn_proportional_to_psi_to_the_sixth():
    """The proposal draws follow ``p ∝ psi^alpha`` with the policy's default ``alpha = 6`` (fixed seed).

    On the policy's own grasp map of a height ramp, 4000 first draws of the sampling function from the
    log-probabilities the policy hands it (``alpha * log psi``, the test above) have a mean ``log psi``
    within 4 standard errors of what ``psi^6`` predicts, and more than 10 from what ``psi^3`` or ``psi^1``
    predicts: the test tells those exponents apart.
    """
    from torchrl_pp.policy.inference import gumbel_topk

    policy = PickPlacePolicy(RampNets(), options=PolicyOptions(rotations=3, num_proposals=1),
                             geometry=GeometryOptions(openings=(0.05,)), keep_maps=True)
    policy(ramp_images())
    logits = policy.last[0]["grasp_logits"].flatten().double()
    ok = torch.isfinite(logits)
    log_psi = F.logsigmoid(logits[ok])
    assert float(log_psi.max() - log_psi.min()) > 3.0  # psi spreads over more than a factor of 20
    logp = torch.where(ok, policy.alpha * F.logsigmoid(logits), -math.inf)
    g = torch.Generator().manual_seed(0)
    n = 4000
    drawn = torch.stack([gumbel_topk(logp, 3, generator=g)[0] for _ in range(n)])
    assert ok[drawn].all()  # never an unsafe cell
    observed = float(F.logsigmoid(logits[drawn]).mean())

    def predicted(alpha):  # mean and standard error of the mean log psi of n draws under psi^alpha
        p = torch.softmax(alpha * log_psi, 0)
        mean = float((p * log_psi).sum())
        return mean, float((p * (log_psi - mean) ** 2).sum().sqrt()) / math.sqrt(n)

    mean6, se6 = predicted(6.0)
    assert abs(observed - mean6) < 4 * se6, (observed, mean6, se6)
    for alpha in (1.0, 3.0):
        mean, se = predicted(alpha)
        assert abs(observed - mean) > 10 * max(se, se6), (alpha, observed, mean)


@pytest.mark.e2e
def test_the_shipped_general_model_stays_above_its_floor(tmp_path):
    """The shipped general model in the paper's cell (its nets and its Window Match NN's re-ranking, one action
    per try, none of the cell-side additions), on fixed scenes:
    placement in isolation and 1-of-5 selection stay above a floor well beyond chance (measured on these
    scenes: 1.8 mm and 6 of 6; a random-weight model reads tens of millimetres and about 1 in 5)."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    pytest.importorskip("sapien")
    model = Path(__file__).resolve().parents[1] / "models" / "general.pt"
    out = tmp_path / "eval"
    proc = subprocess.run([sys.executable, "-m", "torchrl_pp", "eval", str(model), "--profile", "paper", "profile.rerank_top=200", "--only",
                           "placement", "selection", "--no-baselines", "--no-clutter", "--objects", "primitives",
                           "--episodes", "6", "--counts", "selection=6", "--out", str(out), "--no-progress"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    report = json.loads((out / "report.json").read_text())
    assert report["profile"]["name"] == "paper"  # the resolved profile, recorded
    iso = report["placement"]["primitives"]["default/isolation"]
    assert iso["translation_mm"]["n"] == 6 and iso["translation_mm"]["mean"] < 6.0
    assert iso["rotation_deg"]["mean"] < 20.0
    selection = report["selection"]["primitives"]["systems"]["default"]["success"]
    assert selection["n"] == 6 and selection["mean"] >= 4 / 6
