"""Grasp, Place and Merge NN: shapes, TensorDict wiring, checkpoints, BatchNorm folding and
the window/dense identity the fast inference relies on."""
import math

import pytest
import torch
from tensordict import TensorDict

from torchrl_pp import geometry as geo
from torchrl_pp.keys import (GRASP_EMBEDDING, GRASP_REWARD, GRASP_WINDOW, MERGE_REWARD, PLACE_EMBEDDING,
                             PLACE_REWARD, PLACE_WINDOW, TARGET_WINDOW)
from torchrl_pp.nets import (MERGE_INPUTS, GraspNet, MergeNet, NetConfig, PickPlaceNets, PlaceNet, fold_batchnorm,
                             make_grasp_module, make_merge_module, make_place_module, make_training_graph)

SMALL = NetConfig(width=0.25)


def calibrated(nets, seed=0, scale=1.0):
    """Set BatchNorm running statistics from a few random batches (as training would), so
    untrained nets are not near-constant (their activations shrink layer by layer otherwise)
    and eval-mode BatchNorm is far from the identity."""
    g = torch.Generator().manual_seed(seed)
    for m in nets.modules():
        if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
            m.momentum = None  # cumulative average
    nets.train()
    with torch.no_grad():
        for _ in range(2):
            w = torch.rand(16, nets.config.in_channels, 32, 32, generator=g) * scale
            _, zg = nets.grasp(w)
            _, zp = nets.place(w, w.roll(5, -1))
            nets.merge(zg, zp.roll(1, 0))
            if getattr(nets, "match", None) is not None:
                nets.match(w, w.roll(3, -2), w.roll(5, -1))
    return nets.eval()


def randomize_bn(module, seed=0):
    """Non-trivial BatchNorm statistics, so folding and eval mode are really exercised."""
    g = torch.Generator().manual_seed(seed)
    for m in module.modules():
        if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
            n = m.num_features
            m.running_mean.copy_(torch.randn(n, generator=g) * 0.5)
            m.running_var.copy_(torch.rand(n, generator=g) + 0.5)
            m.weight.data.copy_(torch.rand(n, generator=g) + 0.5)
            m.bias.data.copy_(torch.randn(n, generator=g) * 0.3)
    return module


def test_window_shapes_any_batch():
    nets = PickPlaceNets(SMALL).eval()
    for lead in [(), (3,), (2, 3)]:
        w = torch.rand(*lead, 1, 32, 32)
        psi, zg = nets.grasp(w)
        xp, zp = nets.place(w, w)
        xi = nets.merge(zg, zp)
        assert psi.shape == (*lead, 4) and zg.shape == (*lead, 48)
        assert xp.shape == (*lead, 1) and zp.shape == (*lead, 48) and xi.shape == (*lead, 1)


def test_paper_sizes_and_maps():
    nets = PickPlaceNets().eval()  # paper widths
    r, e = nets.grasp.forward_maps(torch.rand(1, 1, 110, 110))
    assert r.shape == (1, 4, 40, 40) and e.shape == (1, 48, 40, 40)
    r, e = nets.place.forward_maps(torch.rand(1, 2, 110, 110))
    assert r.shape == (1, 1, 79, 79) and e.shape == (1, 48, 79, 79)
    # trunk_window: what one cell of the trunk output covers
    assert nets.grasp.trunk(torch.rand(1, 1, 32, 32)).shape[-1] == GraspNet.trunk_window
    assert nets.place.trunk(torch.rand(1, 2, 32, 32)).shape[-1] == PlaceNet.trunk_window
    with pytest.raises(ValueError, match="windows"):
        nets.grasp(torch.rand(1, 1, 40, 40))


def test_rgbd_primitives_embedding_config():
    cfg = NetConfig(in_channels=4, primitives=3, embedding_size=16, width=0.25)
    nets = PickPlaceNets(cfg).eval()
    w = torch.rand(2, 4, 32, 32)
    psi, zg = nets.grasp(w)
    xp, zp = nets.place(w, w)
    assert psi.shape == (2, 3) and zg.shape == (2, 16) and nets.merge(zg, zp).shape == (2, 1)
    assert nets.place.trunk[0][0].in_channels == 8


def test_tensordict_modules_and_graph_custom_keys():
    nets = PickPlaceNets(SMALL)
    w = torch.rand(5, 1, 32, 32)
    td = TensorDict({GRASP_WINDOW: w, PLACE_WINDOW: w, TARGET_WINDOW: w.flip(-1)}, [5])
    out = make_training_graph(nets)(td)
    for k, s in [(GRASP_REWARD, (5, 4)), (GRASP_EMBEDDING, (5, 48)), (PLACE_REWARD, (5, 1)),
                 (PLACE_EMBEDDING, (5, 48)), (MERGE_REWARD, (5, 1))]:
        assert out[k].shape == s and out[k].dtype == torch.float32
    # the graph shares the nets' parameters (the optimiser sees one set)
    g = make_training_graph(nets)
    assert {id(p) for p in g.parameters()} == {id(p) for p in nets.parameters()}
    # configurable keys
    m = make_grasp_module(nets.grasp, in_key="gw", out_keys=("gr", "ge"))
    p = make_place_module(nets.place, in_keys=("pw", "tw"), out_keys=("pr", "pe"))
    mm = make_merge_module(nets.merge, in_keys=("ge", "pe"), out_key="mr")
    td2 = mm(p(m(TensorDict({"gw": w, "pw": w, "tw": w}, [5]))))
    assert td2["mr"].shape == (5, 1)
    # gradients flow to all three nets
    out[MERGE_REWARD].sum().add(out[GRASP_REWARD].sum()).add(out[PLACE_REWARD].sum()).backward()
    assert all(p.grad is not None for p in nets.parameters())


def test_checkpoint_round_trip(tmp_path):
    nets = randomize_bn(PickPlaceNets(NetConfig(width=0.25, primitives=3)))
    torch.save(nets.checkpoint(), tmp_path / "n.pt")
    again = PickPlaceNets.from_checkpoint(str(tmp_path / "n.pt")).eval()
    nets.eval()
    w = torch.rand(2, 1, 32, 32)
    assert again.config == nets.config
    torch.testing.assert_close(again.grasp(w)[0], nets.grasp(w)[0])


@pytest.mark.parametrize("kind", [k for k in MERGE_INPUTS if k != "difference"])
def test_wider_merge_inputs_broadcast_fold_and_load_the_papers_weights_unchanged(kind):
    """A Merge NN with a wider input (merge_features) takes the proposals' broadcast pairs and folds
    like the paper's; the paper's weights load into it and give the same logits, so a trained model
    can be trained on with it; other weights give other logits (the new inputs count)."""
    torch.manual_seed(0)
    paper = randomize_bn(MergeNet(SMALL)).eval()
    wider = MergeNet(NetConfig(width=0.25, merge_input=kind)).eval()
    assert wider.mlp[0].in_features == 2 * 48
    wider.load_state_dict(paper.state_dict())
    zg, zp = torch.randn(5, 1, 48), torch.randn(1, 3, 48)  # n_g x n_p pairs, as in inference
    out = wider(zg, zp)
    assert out.shape == (5, 3, 1)
    torch.testing.assert_close(out, paper(zg, zp), atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(fold_batchnorm(wider)(zg, zp), out, atol=1e-4, rtol=1e-4)
    with torch.no_grad():
        wider.mlp[0].weight[:, 48:].normal_()
    assert not torch.allclose(wider(zg, zp), out, atol=1e-3)
    with pytest.raises(ValueError, match="merge_input 'sum' is none of"):
        NetConfig(merge_input="sum")


def test_fold_batchnorm_exact():
    torch.manual_seed(0)
    nets = randomize_bn(PickPlaceNets(SMALL)).eval()
    x = torch.rand(2, 1, 50, 50)
    for net, inp in [(nets.grasp, x), (nets.place, torch.cat([x, x.flip(-1)], 1))]:
        ref = net.forward_maps(inp)
        got = fold_batchnorm(net).forward_maps(inp)
        for a, b in zip(ref, got):
            torch.testing.assert_close(a, b, atol=1e-4, rtol=1e-4)
    z1, z2 = torch.randn(7, 48), torch.randn(7, 48)
    torch.testing.assert_close(fold_batchnorm(nets.merge)(z1, z2), nets.merge(z1, z2), atol=1e-4, rtol=1e-4)
    # folded copies carry no BatchNorm or Dropout and do not track gradients
    f = fold_batchnorm(nets.place)
    assert not any(isinstance(m, (torch.nn.BatchNorm2d, torch.nn.Dropout)) for m in f.modules())
    assert not any(p.requires_grad for p in f.parameters())


def test_dense_cell_equals_window_of_the_pose():
    """The contract the fast inference relies on: a dense-map cell on the rotated image is
    the net on the crop_windows window of cell_to_pose (REFERENCE §1, geometry docstring)."""
    torch.manual_seed(1)
    nets = randomize_bn(PickPlaceNets(SMALL)).eval()
    img = torch.rand(1, 1, 64, 64) * 0.03
    angle = torch.tensor([0.7])
    rot = geo.rotate_images(img, angle)[:, 0]
    with torch.no_grad():
        gmap, gemb = nets.grasp.forward_maps(rot)
        pmap, pemb = nets.place.forward_maps(torch.cat([rot, rot], 1))
        for r, c in [(0, 0), (5, 9), (16, 3)]:
            pose = geo.cell_to_pose(angle[0], torch.tensor(float(r)), torch.tensor(float(c)), stride=2, size=64)
            win = geo.crop_windows(img, pose[None])
            psi, zg = nets.grasp(win)
            torch.testing.assert_close(psi[0], gmap[0, :, r, c], atol=1e-4, rtol=1e-4)
            torch.testing.assert_close(zg[0], gemb[0, :, r, c], atol=1e-4, rtol=1e-4)
            pose = geo.cell_to_pose(angle[0], torch.tensor(float(2 * r)), torch.tensor(float(c)), size=64)
            win = geo.crop_windows(img, pose[None])
            xp, zp = nets.place(win, win)
            torch.testing.assert_close(xp[0], pmap[0, :, 2 * r, c], atol=1e-4, rtol=1e-4)
            torch.testing.assert_close(zp[0], pemb[0, :, 2 * r, c], atol=1e-4, rtol=1e-4)


def test_window_match_net_loads_a_paper_model_keeps_its_own_weights_and_draws_no_random_numbers():
    from torchrl_pp.nets import WindowMatchNet

    torch.manual_seed(0)
    paper = randomize_bn(PickPlaceNets(SMALL))
    nets = PickPlaceNets(NetConfig(width=0.25, window_match=True))
    own = {k: v.clone() for k, v in nets.match.state_dict().items()}
    wrapped = torch.nn.ModuleDict({"nets": nets})  # inside a larger module too (a policy in a checkpoint)
    wrapped.load_state_dict(torch.nn.ModuleDict({"nets": paper}).state_dict())
    got = nets.state_dict()
    assert all(torch.equal(got[k], v) for k, v in paper.state_dict().items())
    assert all(torch.equal(nets.match.state_dict()[k], v) for k, v in own.items())
    # a model that has one loads it
    again = PickPlaceNets(NetConfig(width=0.25, window_match=True))
    again.load_state_dict(nets.state_dict())
    assert all(torch.equal(again.match.state_dict()[k], v) for k, v in own.items())

    # training it draws no random numbers: adding it leaves the other nets' dropout as it was
    net = WindowMatchNet(SMALL).train()
    w = torch.rand(4, 3, 1, 32, 32)
    state = torch.get_rng_state()
    net(w[:, 0], w[:, 1], w[:, 2]).sum().backward()
    assert torch.equal(torch.get_rng_state(), state)
    assert not any(isinstance(m, torch.nn.Dropout) for m in net.modules())
    # it compares the windows: the place pair moved by a pixel gives another logit
    net.eval()
    a = net(w[:, 0], w[:, 1], w[:, 2])
    b = net(w[:, 0], w[:, 1].roll(1, -1), w[:, 2].roll(1, -1))
    assert a.shape == (4, 1) and not torch.allclose(a, b)
