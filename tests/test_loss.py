"""PickPlaceLoss: eq. 1's NCE correction, the masks and weights, and the real graph."""
from __future__ import annotations


import pytest
import torch
import torch.nn.functional as F
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from torchrl_pp import keys as K
from torchrl_pp.data.buffer import TrainingSampler
from torchrl_pp.data.samples import PLACE_VALID
from torchrl_pp.keys import SampleType
from torchrl_pp.objectives.loss import PickPlaceLoss, nce_logits

from synthetic import make_synthetic_transitions


class Given(torch.nn.Module):
    """A stand-in graph that outputs logits stored in the tensordict (so tests control z)."""

    def forward(self, g, p, m):
        return g, p, m


def stub_graph():
    return TensorDictModule(Given(), in_keys=["zg", "zp", "zm"],
                            out_keys=[K.GRASP_REWARD, K.PLACE_REWARD, K.MERGE_REWARD])


def batch(n=6, *, seed=0, types=None, log_p=None, valid=None, label=None):
    g = torch.Generator().manual_seed(seed)
    types = torch.tensor(types if types is not None else [0, 1, 2, 3, 4, 5][:n] * (n // 6 or 1))[:n]
    lab = torch.tensor([SampleType(int(t)).label for t in types]).unsqueeze(-1) if label is None else label
    return TensorDict({
        "zg": torch.randn(n, 4, generator=g, requires_grad=True),
        "zp": torch.randn(n, 1, generator=g, requires_grad=True),
        "zm": torch.randn(n, 1, generator=g, requires_grad=True),
        K.GRASP_LABEL: (torch.rand(n, 1, generator=g) > 0.5).float(),
        K.CONTRASTIVE_LABEL: lab.float(),
        K.SAMPLE_TYPE: types.long(),
        K.LOG_P: torch.log(torch.rand(n, 1, generator=g) * 0.8 + 0.1) if log_p is None else log_p,
        K.PRIMITIVE: torch.randint(0, 4, (n,), generator=g),
        PLACE_VALID: torch.ones(n, 1, dtype=torch.bool) if valid is None else valid,
    }, [n])


def test_nce_correction_changes_logits_exactly_by_minus_log_p():
    td = batch(6)
    loss = PickPlaceLoss(stub_graph())
    z = td["zm"]
    y = loss.corrected_logits(z, td)
    assert torch.equal(y - z, -td[K.LOG_P]) or torch.allclose(y - z, -td[K.LOG_P], atol=1e-7, rtol=0)
    torch.testing.assert_close(nce_logits(z, td[K.LOG_P]), z - td[K.LOG_P])
    # the loss with correction == the uncorrected loss on logits shifted by -log p
    corrected = PickPlaceLoss(stub_graph(), positive_weight=0.0, place_type_weights={})
    plain = PickPlaceLoss(stub_graph(), positive_weight=0.0, place_type_weights={}, nce_correction=False)
    a = corrected(td.clone())
    shifted = td.clone()
    shifted["zp"] = td["zp"] - td[K.LOG_P]
    shifted["zm"] = td["zm"] - td[K.LOG_P]
    b = plain(shifted)
    torch.testing.assert_close(a["loss_place"], b["loss_place"])
    torch.testing.assert_close(a["loss_merge"], b["loss_merge"])
    # and matches eq. 1 written out: BCE(sigma(z - log p), C)
    ref = F.binary_cross_entropy(torch.sigmoid(td["zm"] - td[K.LOG_P]), td[K.CONTRASTIVE_LABEL])
    torch.testing.assert_close(a["loss_merge"], 2.0 * ref, atol=1e-6, rtol=1e-5)  # merge weight 2
    # log p = 0 (p = 1) is no correction
    td0 = td.clone()
    td0[K.LOG_P] = torch.zeros(6, 1)
    torch.testing.assert_close(corrected(td0)["loss_merge"], plain(td0)["loss_merge"])


def test_grasp_term_uses_the_executed_primitive_and_grasp_types():
    td = batch(6, types=[0, 0, 6, 3, 3, 4])
    loss = PickPlaceLoss(stub_graph())
    out = loss(td.clone())
    zg = td["zg"].gather(1, td[K.PRIMITIVE].unsqueeze(1)).squeeze(1)
    m = torch.tensor([1, 1, 1, 0, 0, 0], dtype=torch.bool)  # hindsight and grasp-only
    ref = F.binary_cross_entropy_with_logits(zg[m], td[K.GRASP_LABEL].flatten()[m])
    torch.testing.assert_close(out["loss_grasp"], ref)
    # other primitives' logits do not matter
    td2 = td.clone()
    other = torch.ones(6, 4, dtype=torch.bool)
    other[torch.arange(6), td[K.PRIMITIVE]] = False
    td2["zg"] = torch.where(other, torch.full_like(td["zg"], 99.0), td["zg"])
    torch.testing.assert_close(loss(td2)["loss_grasp"], out["loss_grasp"])


def test_place_terms_only_on_valid_samples_with_weights():
    valid = torch.tensor([[True], [True], [False], [True], [False], [True]])
    td = batch(6, types=[0, 1, 2, 3, 4, 5], valid=valid)
    loss = PickPlaceLoss(stub_graph(), positive_weight=3.0)
    out = loss(td.clone())
    # invalid samples (failed grasps, unmet definitions) get no gradient in place/merge
    (out["loss_place"] + out["loss_merge"]).backward()
    assert (td["zp"].grad[~valid.flatten()] == 0).all() and (td["zm"].grad[~valid.flatten()] == 0).all()
    # other hindsight (index 5) trains only the merge net by default
    assert td["zp"].grad[5].abs().sum() == 0 and td["zm"].grad[5].abs().sum() > 0
    # explicit reference for the merge term: weights 1 + 3 C, mean over the valid samples
    y = (td["zm"] - td[K.LOG_P]).detach().flatten()
    c = td[K.CONTRASTIVE_LABEL].flatten()
    bce = F.binary_cross_entropy_with_logits(y, c, reduction="none")
    w = (1 + 3 * c) * valid.flatten().float()
    torch.testing.assert_close(out["loss_merge"].detach(), 2.0 * (bce * w).sum() / valid.sum())


def test_weights_and_diagnostics():
    td = batch(6)
    a = PickPlaceLoss(stub_graph(), grasp_weight=1.0, place_weight=1.0, merge_weight=4.0)(td.clone())
    b = PickPlaceLoss(stub_graph(), grasp_weight=2.0, place_weight=0.5, merge_weight=1.0)(td.clone())
    torch.testing.assert_close(b["loss_grasp"], 2 * a["loss_grasp"])
    torch.testing.assert_close(b["loss_place"], 0.5 * a["loss_place"])
    torch.testing.assert_close(b["loss_merge"], a["loss_merge"] / 4)
    for t in SampleType:
        if t <= SampleType.OTHER_HINDSIGHT:  # the batch holds types 0-5
            assert f"bce_merge_{t.name.lower()}" in a.keys()
            assert not a[f"bce_merge_{t.name.lower()}"].requires_grad
    # only the three terms are losses (TorchRL sums every "loss*" entry)
    assert sorted(k for k in a.keys() if k.startswith("loss")) == ["loss_grasp", "loss_merge", "loss_place"]


@pytest.mark.parametrize("stype", [SampleType.GRASP_JIGGLE, SampleType.OTHER_GRASP, SampleType.TURN_JIGGLE])
def test_grasp_match_types_train_the_merge_nn_only(stype):
    td = batch(6, types=[stype] * 6)
    out = PickPlaceLoss(stub_graph())(td)
    assert float(out["loss_grasp"]) == 0.0 and float(out["loss_place"]) == 0.0
    assert float(out["loss_merge"]) > 0.0
    out["loss_merge"].backward()
    assert td["zm"].grad.abs().sum() > 0 and td["zp"].grad is None


def test_set_keys():
    td = batch(6)
    td.rename_key_(K.LOG_P, "my_log_p")
    loss = PickPlaceLoss(stub_graph())
    with pytest.raises(KeyError):
        loss(td.clone())
    loss.set_keys(log_p="my_log_p")
    assert "my_log_p" in loss.in_keys
    loss(td.clone())
    with pytest.raises(ValueError):
        loss.set_keys(not_a_key="x")


def test_real_graph_gradients_reach_all_three_nets():
    from torchrl_pp.nets import NetConfig, PickPlaceNets, make_training_graph

    torch.manual_seed(0)
    nets = PickPlaceNets(NetConfig(width=0.25))
    loss = PickPlaceLoss(make_training_graph(nets))
    data = make_synthetic_transitions(12, steps_per_episode=3, seed=0)
    b = TrainingSampler(data, seed=0).sample(24)
    out = loss(b)
    (out["loss_grasp"] + out["loss_place"] + out["loss_merge"]).backward()
    for name, net in (("grasp", nets.grasp), ("place", nets.place), ("merge", nets.merge)):
        g = sum(float(p.grad.abs().sum()) for p in net.parameters() if p.grad is not None)
        assert g > 0, f"no gradient in the {name} net"
    assert set(loss.parameters()) == set(nets.parameters())


def test_window_match_term_is_the_merge_term_on_its_own_logit_and_trains_only_its_net():
    """``loss_match`` is written only when the graph writes a match logit: the merge term's NCE
    (same labels, weights, valid samples) on that logit, times ``match_weight``; ``total`` sums
    every term, and the Window Match NN's gradient reaches no other net."""
    from torchrl_pp.nets import NetConfig, PickPlaceNets, make_training_graph

    td = batch(6, types=[0, 1, 2, 3, 5, 5], valid=torch.tensor([[True], [True], [False], [True], [True], [True]]))
    graph = TensorDictModule(lambda g, p, m: (g, p, m, m.detach().clone().requires_grad_()),
                             in_keys=["zg", "zp", "zm"],
                             out_keys=[K.GRASP_REWARD, K.PLACE_REWARD, K.MERGE_REWARD, K.MATCH_REWARD])
    out = PickPlaceLoss(graph, merge_weight=2.0, match_weight=3.0)(td.clone())
    torch.testing.assert_close(out["loss_match"], 1.5 * out["loss_merge"].detach())
    assert "bce_match_hindsight" in out.keys()
    torch.testing.assert_close(PickPlaceLoss.total(out), out["loss_grasp"] + out["loss_place"] + out["loss_merge"]
                               + out["loss_match"])
    assert "loss_match" not in PickPlaceLoss(stub_graph())(td.clone()).keys()

    torch.manual_seed(0)
    nets = PickPlaceNets(NetConfig(width=0.25, window_match=True))
    loss = PickPlaceLoss(make_training_graph(nets))
    b = TrainingSampler(make_synthetic_transitions(12, steps_per_episode=3, seed=0), seed=0).sample(24)
    loss(b)["loss_match"].backward()
    assert sum(float(p.grad.abs().sum()) for p in nets.match.parameters()) > 0
    others = (nets.grasp, nets.place, nets.merge)
    assert all(p.grad is None for net in others for p in net.parameters())
