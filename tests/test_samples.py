"""The paper's sample types (§III-C): each transform produces what its definition says."""
from __future__ import annotations

import math

import pytest
import torch
from torchrl.data import LazyMemmapStorage, TensorDictReplayBuffer

from torchrl_pp import geometry
from torchrl_pp import keys as K
from torchrl_pp.data.buffer import TrainingSampler, TransitionStore, make_transition_buffer
from torchrl_pp.keys import SampleType
from torchrl_pp.data.samples import (
    PLACE_VALID,
    placed_object_kept,
    AugmentedHindsightSample,
    FurtherHindsightSample,
    GoalSample,
    GraspJiggleSample,
    GraspOnlySample,
    HindsightSample,
    NegativeForesightSample,
    OtherGraspSample,
    OtherHindsightSample,
    TransitionIndex,
    TurnJiggleSample,
    jiggle_poses,
    sample_jiggle,
)

from synthetic import make_synthetic_transitions


@pytest.fixture(scope="module")
def data():
    # 5 bin episodes of 4 steps, some failed grasps, stored in a shuffled order so nothing
    # can rely on storage order matching time order
    td = make_synthetic_transitions(20, steps_per_episode=4, success_rate=0.8, clutter=1, seed=3)
    perm = torch.randperm(20, generator=torch.Generator().manual_seed(0))
    return td[perm].clone()


def crop(images, poses):
    return geometry.crop_windows(images, poses)


def test_hindsight_is_the_measured_pair(data):
    out = HindsightSample(log_p=math.log(0.3))(data.clone())
    pose = data[K.PLACE_POSE]
    torch.testing.assert_close(out[K.PLACE_WINDOW], crop(data[K.PLACE_IMAGE], pose))
    torch.testing.assert_close(out[K.TARGET_WINDOW], crop(data["next", K.RESULT_IMAGE], pose))
    torch.testing.assert_close(out[K.GRASP_WINDOW], crop(data[K.GRASP_IMAGE], data[K.GRASP_POSE]))
    assert out.batch_size == data.batch_size
    assert (out[K.CONTRASTIVE_LABEL] == 1).all()
    assert (out[K.SAMPLE_TYPE] == SampleType.HINDSIGHT).all()
    torch.testing.assert_close(out[K.LOG_P], torch.full((20, 1), math.log(0.3)))
    succ = data["next", K.GRASP_SUCCESS]
    assert (out[K.GRASP_LABEL] == succ.float()).all()
    # failed grasps train the Grasp NN only
    assert (out[PLACE_VALID] == succ).all() and not succ.all()
    assert (out[K.PRIMITIVE] == data[K.GRASP_PRIMITIVE]).all()
    # the target differs from the place-before where an object was placed
    assert ((out[K.TARGET_WINDOW] - out[K.PLACE_WINDOW]).abs().amax((1, 2, 3)) > 0.005)[succ.flatten()].all()


@pytest.mark.parametrize("t_bin", [None, 1, 2])
def test_further_hindsight_same_episode_later_in_time(data, t_bin):
    tr = FurtherHindsightSample(source=data, t_bin=t_bin, seed=0)
    tr.partner_key = "partner"
    ep, st = data["next", K.BIN_EPISODE], data["next", K.BIN_STEP]
    seen_offsets = set()
    for _ in range(10):
        out = tr(data.clone())
        j = out["partner"]
        has = j >= 0
        # a partner exists only where a later step is within reach and still shows the placed object
        max_step = torch.stack([st[ep == e].max() for e in ep])
        reach = max_step - st
        assert not has[reach < 1].any()
        assert has.any()
        before = crop(data[K.PLACE_IMAGE], data[K.PLACE_POSE])
        result = crop(data["next", K.RESULT_IMAGE], data[K.PLACE_POSE])
        assert placed_object_kept(before[has], result[has], out[K.TARGET_WINDOW][has]).all()
        assert (out[PLACE_VALID].flatten() == (has & data["next", K.GRASP_SUCCESS].flatten())).all()
        jj = j[has]
        assert (ep[jj] == ep[has]).all(), "partner from another bin episode"
        off = st[jj] - st[has]
        assert (off >= 1).all(), "partner not later in time"
        if t_bin is not None:
            assert (off <= t_bin).all()
        seen_offsets.update(off.tolist())
        # target: the later result, cut at this transition's place pose
        torch.testing.assert_close(out[K.TARGET_WINDOW][has],
                                   crop(data["next", K.RESULT_IMAGE][jj], data[K.PLACE_POSE][has]))
        torch.testing.assert_close(out[K.PLACE_WINDOW], crop(data[K.PLACE_IMAGE], data[K.PLACE_POSE]))
        assert (out[K.CONTRASTIVE_LABEL] == 1).all()
    assert seen_offsets == set(range(1, (3 if t_bin is None else t_bin) + 1))


def test_further_hindsight_from_memmap_store(tmp_path, data):
    store = TransitionStore(tmp_path / "store", capacity=64)
    store.extend(data)
    tr = FurtherHindsightSample(source=store, seed=0)
    tr.partner_key = "partner"
    out = tr(data.clone())
    j = out["partner"]
    stored = store.storage[j.clamp_min(0)]
    has = j >= 0
    assert (stored["next", K.BIN_EPISODE][has] == data["next", K.BIN_EPISODE][has]).all()
    assert (stored["next", K.BIN_STEP][has] > data["next", K.BIN_STEP][has]).all()


@pytest.mark.parametrize("variant", [0, 1, 2])
def test_negative_foresight_variants(data, variant):
    probs = [0.0, 0.0, 0.0]
    probs[variant] = 1.0
    out = NegativeForesightSample(variant_probs=probs)(data.clone())
    before = crop(data[K.PLACE_IMAGE], data[K.PLACE_POSE])
    after = crop(data["next", K.RESULT_IMAGE], data[K.PLACE_POSE])
    expect = {0: (before, before), 1: (after, after), 2: (after, before)}[variant]
    torch.testing.assert_close(out[K.PLACE_WINDOW], expect[0])
    torch.testing.assert_close(out[K.TARGET_WINDOW], expect[1])
    assert (out[K.CONTRASTIVE_LABEL] == 0).all()
    assert (out[K.SAMPLE_TYPE] == SampleType.NEGATIVE_FORESIGHT).all()


def test_negative_foresight_mixes_variants(data):
    tr = NegativeForesightSample(variant_key="variant", seed=0)
    big = torch.cat([data] * 10).clone()
    v = tr(big)["variant"]
    counts = torch.bincount(v, minlength=3).float() / v.numel()
    assert (counts > 0.1).all()


def test_jiggle_never_below_minimum():
    j = sample_jiggle(200_000, generator=torch.Generator().manual_seed(0))
    trans_mm = j[:, :2].norm(dim=1) * 1000
    rot_deg = j[:, 2].abs().rad2deg()
    # the paper: at least 1 mm or 3 deg; these defaults give both on every draw
    assert float(trans_mm.min()) >= 1.0
    assert float(rot_deg.min()) >= 3.0
    assert float(j[:, :2].abs().min()) >= 0.001 - 1e-7 and float(j[:, 2].abs().min()) >= 0.06 - 1e-6
    assert float(j[:, :2].abs().max()) <= 0.05 + 1e-7 and float(j[:, 2].abs().max()) <= 1.5 + 1e-6
    # triangular with mode 6 mm: the median magnitude sits between min and max, near the mode
    med = float(j[:, 0].abs().median())
    assert 0.006 < med < 0.025
    # both signs
    assert (j > 0).any(0).all() and (j < 0).any(0).all()


def test_augmented_hindsight_windows_at_the_jiggled_pose(data):
    tr = AugmentedHindsightSample(jiggle_key="jiggle", seed=1)
    out = tr(data.clone())
    jig = out["jiggle"]
    pose = data[K.PLACE_POSE]
    jp = jiggle_poses(pose, jig)
    torch.testing.assert_close(out[K.PLACE_WINDOW], crop(data[K.PLACE_IMAGE], jp))
    torch.testing.assert_close(out[K.TARGET_WINDOW], crop(data["next", K.RESULT_IMAGE], jp))
    # measured on the poses themselves: every jiggled negative is at least 1 mm or 3 deg off (the paper)
    d_mm = (jp[:, :2] - pose[:, :2]).norm(dim=1) * 1000
    d_deg = (jp[:, 3] - pose[:, 3]).abs().rad2deg()
    assert ((d_mm >= 1.0) | (d_deg >= 3.0)).all()
    # the offset is in the pose frame: rotating back recovers (dx, dy)
    c, s = torch.cos(pose[:, 3]), torch.sin(pose[:, 3])
    d = jp[:, :2] - pose[:, :2]
    local = torch.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], -1)
    torch.testing.assert_close(local, jig[:, :2], atol=1e-6, rtol=0)
    assert (out[K.CONTRASTIVE_LABEL] == 0).all()


def test_grasp_jiggle_moves_only_the_grasp_window_along_the_jaws(data):
    out = GraspJiggleSample(jiggle_key="jiggle", flip=0.5, seed=2)(data.clone())
    jig = out["jiggle"]
    assert (jig[:, 0] == 0).all()  # never along the closing axis: the jaws would centre the object
    flipped = jig[:, 2] != 0
    assert flipped.any() and (~flipped).any()
    torch.testing.assert_close(jig[flipped, 2], torch.full((int(flipped.sum()),), math.pi))
    assert (jig[~flipped, 1].abs() >= 0.002 - 1e-7).all() and (jig[:, 1].abs() <= 0.03 + 1e-7).all()
    gp = jiggle_poses(data[K.GRASP_POSE], jig)
    torch.testing.assert_close(out[K.GRASP_WINDOW], crop(data[K.GRASP_IMAGE], gp))
    assert not torch.allclose(out[K.GRASP_WINDOW], crop(data[K.GRASP_IMAGE], data[K.GRASP_POSE]))
    # the place pair is the real hindsight pair
    torch.testing.assert_close(out[K.PLACE_WINDOW], crop(data[K.PLACE_IMAGE], data[K.PLACE_POSE]))
    torch.testing.assert_close(out[K.TARGET_WINDOW], crop(data["next", K.RESULT_IMAGE], data[K.PLACE_POSE]))
    assert (out[K.CONTRASTIVE_LABEL] == 0).all()
    assert (out[PLACE_VALID].flatten() == data["next", K.GRASP_SUCCESS].flatten()).all()
    with pytest.raises(ValueError):
        GraspJiggleSample(minimum=0.0005)


def test_augmented_hindsight_turn_only_share_turns_without_moving(data):
    big = data[torch.arange(len(data)).repeat(25)]  # 200 draws over the same transitions
    out = AugmentedHindsightSample(turn_only=0.5, move_only=0.0, log_uniform=False, jiggle_key="jiggle", seed=3)(big.clone())
    jig = out["jiggle"]
    still = (jig[:, :2] == 0).all(1)
    assert 0.35 < float(still.float().mean()) < 0.65
    # the turned-only pairs still turn by at least the minimum; the others also move >= 1 mm
    assert (jig[still, 2].abs() >= 0.06 - 1e-7).all()
    assert (jig[~still, :2].abs() >= 0.001 - 1e-7).all()
    jp = jiggle_poses(big[K.PLACE_POSE], jig)
    torch.testing.assert_close(jp[still, :2], big[K.PLACE_POSE][still, :2])
    torch.testing.assert_close(out[K.TARGET_WINDOW], crop(big["next", K.RESULT_IMAGE], jp))
    assert (out[K.CONTRASTIVE_LABEL] == 0).all()
    # off (the authors' code), every jiggle moves and turns, and the stream is sample_jiggle's alone
    a = AugmentedHindsightSample(turn_only=0.0, move_only=0.0, log_uniform=False, jiggle_key="jiggle",
                                 seed=3)(data.clone())["jiggle"]
    b = sample_jiggle(len(data), generator=torch.Generator().manual_seed(3))
    torch.testing.assert_close(a, b)
    assert (a[:, :2].abs() >= 0.001 - 1e-7).all() and (a[:, 2].abs() >= 0.06 - 1e-7).all()
    for bad in (-0.1, 1.5, "half"):
        with pytest.raises(ValueError, match="turn_only"):
            AugmentedHindsightSample(turn_only=bad)
    with pytest.raises(ValueError, match="3 deg"):  # a turn-only pair must differ by the paper's 3 deg
        AugmentedHindsightSample(turn_only=0.5, minimum=(0.001, 0.001, 0.02), mode=(0.006, 0.006, 0.32))


def _turned(poses):
    out = poses.clone()
    out[:, 3] = out[:, 3] + math.pi
    return out


def test_half_turn_cuts_every_window_at_theta_plus_pi_and_keeps_the_labels(data):
    plain = HindsightSample(seed=1)(data.clone())
    turned = HindsightSample(half_turn=1.0, seed=1)(data.clone())
    # the gripper turned by a half turn at both ends: the windows the nets would see at theta + pi
    torch.testing.assert_close(turned[K.GRASP_WINDOW], crop(data[K.GRASP_IMAGE], _turned(data[K.GRASP_POSE])),
                               atol=1e-4, rtol=0)
    torch.testing.assert_close(turned[K.PLACE_WINDOW], crop(data[K.PLACE_IMAGE], _turned(data[K.PLACE_POSE])),
                               atol=1e-4, rtol=0)
    torch.testing.assert_close(turned[K.TARGET_WINDOW], crop(data["next", K.RESULT_IMAGE], _turned(data[K.PLACE_POSE])),
                               atol=1e-4, rtol=0)
    assert not torch.allclose(turned[K.GRASP_WINDOW], plain[K.GRASP_WINDOW])
    for key in (K.GRASP_LABEL, K.CONTRASTIVE_LABEL, K.PRIMITIVE, PLACE_VALID, K.SAMPLE_TYPE):
        assert torch.equal(turned[key], plain[key])
    # a share turns some samples and leaves the others as they were
    big = data[torch.arange(len(data)).repeat(10)]
    half = HindsightSample(half_turn=0.5, seed=2)(big.clone())
    ref = HindsightSample(seed=2)(big.clone())
    same = (half[K.GRASP_WINDOW] == ref[K.GRASP_WINDOW]).flatten(1).all(1)
    assert 0.3 < float(same.float().mean()) < 0.7
    assert torch.equal(half[K.TARGET_WINDOW][same], ref[K.TARGET_WINDOW][same])
    torch.testing.assert_close(half[K.TARGET_WINDOW][~same], ref[K.TARGET_WINDOW][~same].flip(-2, -1))
    for bad in (-0.5, 1.5, True, "all"):
        with pytest.raises(ValueError, match="half_turn"):
            HindsightSample(half_turn=bad)


def test_half_turn_comes_after_a_types_own_grasp_window(data):
    # grasp jiggle cuts its own grasp window; the half turn must turn that one, not the executed one
    a = GraspJiggleSample(flip=1.0, jiggle_key="jiggle", seed=4)(data.clone())
    b = GraspJiggleSample(flip=1.0, half_turn=1.0, jiggle_key="jiggle", seed=4)(data.clone())
    torch.testing.assert_close(b["jiggle"], a["jiggle"])  # the turn's draw comes after the jiggle's
    torch.testing.assert_close(b[K.GRASP_WINDOW], a[K.GRASP_WINDOW].flip(-2, -1))
    # flip 1.0 turned the grasp by pi; turned again it is the executed grasp, against the turned place pair
    torch.testing.assert_close(b[K.GRASP_WINDOW], crop(data[K.GRASP_IMAGE], jiggle_poses(data[K.GRASP_POSE], a["jiggle"] * torch.tensor([1.0, 1.0, 0.0]))),
                               atol=1e-4, rtol=0)
    torch.testing.assert_close(b[K.TARGET_WINDOW], crop(data["next", K.RESULT_IMAGE], _turned(data[K.PLACE_POSE])),
                               atol=1e-4, rtol=0)
    assert (b[K.CONTRASTIVE_LABEL] == 0).all()


def test_turn_jiggle_turns_the_real_pair_without_moving_it(data):
    out = TurnJiggleSample(jiggle_key="jiggle", seed=5)(data.clone())
    jig = out["jiggle"]
    assert (jig[:, :2] == 0).all() and (jig[:, 2].abs() >= 0.06 - 1e-7).all()
    turned = data[K.PLACE_POSE].clone()
    turned[:, 3] += jig[:, 2]
    torch.testing.assert_close(out[K.PLACE_WINDOW], crop(data[K.PLACE_IMAGE], turned))
    torch.testing.assert_close(out[K.TARGET_WINDOW], crop(data["next", K.RESULT_IMAGE], turned))
    torch.testing.assert_close(out[K.GRASP_WINDOW], crop(data[K.GRASP_IMAGE], data[K.GRASP_POSE]))  # the executed grasp
    assert (out[K.CONTRASTIVE_LABEL] == 0).all() and (out[K.SAMPLE_TYPE] == SampleType.TURN_JIGGLE).all()
    with pytest.raises(ValueError, match="only turns"):
        TurnJiggleSample(turn_only=0.5)


def test_augmented_hindsight_rejects_too_small_minimum():
    with pytest.raises(ValueError):
        AugmentedHindsightSample(minimum=(0.0005, 0.0005, 0.03), mode=(0.006, 0.006, 0.32))


def test_goal_sample_and_confident_learning(data):
    g = GoalSample(start_epoch=5, loss_threshold=0.7)
    out = g(data.clone())
    torch.testing.assert_close(out[K.TARGET_WINDOW], crop(data[K.GOAL_IMAGE], data[K.PLACE_POSE]))
    torch.testing.assert_close(out[K.PLACE_WINDOW], crop(data[K.PLACE_IMAGE], data[K.PLACE_POSE]))
    assert (out[K.CONTRASTIVE_LABEL] == 0).all()
    ep, st = data["next", K.BIN_EPISODE], data["next", K.BIN_STEP]
    prob = torch.full((20,), 0.2)
    prob[:3] = 0.9  # judged real: -log(1 - 0.9) = 2.3 > 0.7
    prob[3] = 0.45  # -log(0.55) = 0.6 < 0.7: stays
    assert g.update_confident(bin_episode=ep, bin_step=st, probability=prob, epoch=4) == 0  # too early
    assert g.update_confident(bin_episode=ep, bin_step=st, probability=prob, epoch=5) == 3
    excl = g.is_excluded(ep, st)
    assert excl.tolist() == [True] * 3 + [False] * 17
    out = g(data.clone())
    assert not out[PLACE_VALID][:3].any()
    # the exclusion set checkpoints with the state_dict, also through the sampler
    g2 = GoalSample()
    g2.load_state_dict(g.state_dict())
    assert g2.is_excluded(ep, st).tolist() == excl.tolist()
    sampler = TrainingSampler(data, mix={SampleType.GOAL: 1.0}, seed=0)
    sampler.goal.load_state_dict(g.state_dict())
    sd = sampler.state_dict()
    sampler2 = TrainingSampler(data, mix={SampleType.GOAL: 1.0}, seed=0)
    sampler2.load_state_dict(sd)
    assert sampler2.goal.num_excluded == 3
    # excluded goals leave the noise distribution: never drawn again
    b = sampler2.sample(200)
    drawn = set(zip(b[K.BIN_EPISODE].tolist(), b[K.BIN_STEP].tolist()))
    removed = set(zip(ep[:3].tolist(), st[:3].tolist()))
    assert not drawn & removed
    assert b[PLACE_VALID].all()


def test_other_hindsight_is_an_independent_result(data):
    tr = OtherHindsightSample(source=data, seed=0)
    tr.partner_key = "partner"
    out = tr(data.clone())
    j = out["partner"]
    assert (j >= 0).all()
    ep = data["next", K.BIN_EPISODE]
    assert (ep[j] != ep).all(), "other hindsight must come from another bin episode"
    assert data["next", K.GRASP_SUCCESS][j].all(), "its target must show a placed object"
    torch.testing.assert_close(out[K.TARGET_WINDOW], crop(data["next", K.RESULT_IMAGE][j], data[K.PLACE_POSE][j]))
    torch.testing.assert_close(out[K.PLACE_WINDOW], crop(data[K.PLACE_IMAGE], data[K.PLACE_POSE]))
    assert (out[K.CONTRASTIVE_LABEL] == 0).all()


def test_other_grasp_is_the_real_place_pair_with_an_independent_grasp(data):
    tr = OtherGraspSample(source=data, seed=0)
    tr.partner_key = "partner"
    out = tr(data.clone())
    j = out["partner"]
    ep = data["next", K.BIN_EPISODE]
    assert (j >= 0).all() and (ep[j] != ep).all(), "the grasp must come from another bin episode"
    assert data["next", K.GRASP_SUCCESS][j].all(), "its grasp window must hold an object"
    torch.testing.assert_close(out[K.GRASP_WINDOW], crop(data[K.GRASP_IMAGE][j], data[K.GRASP_POSE][j]))
    assert not torch.allclose(out[K.GRASP_WINDOW], crop(data[K.GRASP_IMAGE], data[K.GRASP_POSE]))
    hind = HindsightSample()(data.clone())
    torch.testing.assert_close(out[K.PLACE_WINDOW], hind[K.PLACE_WINDOW])
    torch.testing.assert_close(out[K.TARGET_WINDOW], hind[K.TARGET_WINDOW])
    assert (out[K.CONTRASTIVE_LABEL] == 0).all()
    # place samples only for i's successful grasps, like every place type
    assert out[PLACE_VALID].flatten().tolist() == data["next", K.GRASP_SUCCESS].flatten().tolist()
    # a store of a single bin episode has no independent grasp: not eligible
    one = make_synthetic_transitions(4, steps_per_episode=4, seed=0)
    assert not OtherGraspSample().eligible(TransitionIndex(one).refresh()).any()


def test_grasp_only(data):
    out = GraspOnlySample()(data.clone())
    assert not out[PLACE_VALID].any()
    assert (out[K.GRASP_LABEL] == data["next", K.GRASP_SUCCESS].float()).all()
    torch.testing.assert_close(out[K.GRASP_WINDOW], crop(data[K.GRASP_IMAGE], data[K.GRASP_POSE]))


def test_set_keys_renames(data):
    td = data.clone()
    td.rename_key_(K.PLACE_IMAGE, "depth_place")
    out = HindsightSample().set_keys(place_image="depth_place", target_window="tw")(td)
    assert "tw" in out.keys() and K.TARGET_WINDOW not in out.keys()
    with pytest.raises(ValueError):
        HindsightSample().set_keys(nope="x")


def test_transforms_inside_a_torchrl_buffer(tmp_path, data):
    # the transforms keep the batch size, so they can sit in a TensorDictReplayBuffer
    rb = TensorDictReplayBuffer(storage=LazyMemmapStorage(50, scratch_dir=tmp_path / "s"),
                                transform=AugmentedHindsightSample(seed=0), batch_size=8)
    rb.extend(data)
    s = rb.sample()
    assert s[K.TARGET_WINDOW].shape == (8, 1, 32, 32) and (s[K.CONTRASTIVE_LABEL] == 0).all()
    assert "index" in s.keys()


def test_sampler_mix_types_and_log_p(data):
    mix = {"hindsight": 0.3, SampleType.FURTHER_HINDSIGHT: 0.1, SampleType.NEGATIVE_FORESIGHT: 0.1,
           SampleType.AUGMENTED_HINDSIGHT: 0.3, SampleType.GOAL: 0.1, SampleType.OTHER_HINDSIGHT: 0.1}
    s = TrainingSampler(data, mix=mix, seed=0)
    b = s.sample(50)
    assert b.batch_size == (50,)
    counts = torch.bincount(b[K.SAMPLE_TYPE], minlength=7).tolist()
    assert counts == [15, 5, 5, 15, 5, 5, 0]
    # eq. 1's p(i): the type's share among the place-valid samples, the ones the NCE terms see
    valid = b[PLACE_VALID].flatten()
    assert not valid.all()  # hindsight keeps its failed grasps: the two populations differ here
    for t in mix:
        t = SampleType[t.upper()] if isinstance(t, str) else t
        m = (b[K.SAMPLE_TYPE] == t) & valid
        lp = b[K.LOG_P][m]
        torch.testing.assert_close(lp, torch.full_like(lp, math.log(float(m.sum()) / float(valid.sum()))))
    # labels follow the type; place-trained types come from successful grasps only
    lab = b[K.CONTRASTIVE_LABEL].flatten()
    assert (lab == torch.tensor([SampleType(int(t)).label for t in b[K.SAMPLE_TYPE]])).all()
    succ = data["next", K.GRASP_SUCCESS].flatten()
    non_h = b[K.SAMPLE_TYPE] != SampleType.HINDSIGHT
    assert succ[b["index"][non_h]].all()
    assert b[PLACE_VALID][non_h].all()


def test_sampler_renormalises_unavailable_types():
    # one step per bin episode: no further hindsight exists, its share goes to the others
    data = make_synthetic_transitions(8, steps_per_episode=1, seed=0)
    s = TrainingSampler(data, mix={SampleType.HINDSIGHT: 0.5, SampleType.FURTHER_HINDSIGHT: 0.25,
                                   SampleType.GOAL: 0.25}, seed=0)
    b = s.sample(30)
    assert (b[K.SAMPLE_TYPE] != SampleType.FURTHER_HINDSIGHT).all()
    lp = b[K.LOG_P][b[K.SAMPLE_TYPE] == SampleType.HINDSIGHT]
    torch.testing.assert_close(lp, torch.full_like(lp, math.log(2 / 3)))
    assert s.probabilities()[SampleType.FURTHER_HINDSIGHT] == 0.0


def test_sampler_transform_options_set_the_jiggle_range(data):
    fine = TrainingSampler(data, mix={"augmented_hindsight": 1.0}, seed=0,
                           transform_options={"augmented_hindsight": {"mode": (0.002, 0.002, 0.1),
                                                                      "maximum": (0.004, 0.004, 0.2)}})
    tr = fine.transform(SampleType.AUGMENTED_HINDSIGHT)
    assert tr.mode == (0.002, 0.002, 0.1) and tr.maximum == (0.004, 0.004, 0.2)
    default = TrainingSampler(data, mix={"augmented_hindsight": 1.0}, seed=0)
    assert default.transform(SampleType.AUGMENTED_HINDSIGHT).maximum == (0.05, 0.05, 1.5)
    with pytest.raises(ValueError, match="minimum <= mode <= maximum"):
        TrainingSampler(data, mix={"augmented_hindsight": 1.0},
                        transform_options={"augmented_hindsight": {"mode": (0.0005, 0.002, 0.1)}})
    with pytest.raises(ValueError, match="must be numbers"):
        TrainingSampler(data, mix={"hindsight": None})


def test_store_survives_and_resumes(tmp_path):
    folder = tmp_path / "buffer"
    store = TransitionStore(folder, capacity=100)
    store.extend(make_synthetic_transitions(6, steps_per_episode=3, seed=0))
    store.extend(make_synthetic_transitions(4, steps_per_episode=2, seed=1))
    del store
    again = TransitionStore(folder, capacity=100)
    assert len(again) == 10
    again.extend(make_synthetic_transitions(2, seed=2))
    assert len(TransitionStore(folder, capacity=100)) == 12
    assert len(make_transition_buffer(folder, max_size=100, resume=False)) == 0
    b = TrainingSampler(again, seed=0).sample(16)
    assert b[K.PLACE_WINDOW].shape == (16, 1, 32, 32)


def test_apply_confident_learning_with_a_model(data):
    from tensordict.nn import TensorDictModule

    class Real(torch.nn.Module):  # judges every pair real
        def forward(self, w):
            return torch.full((w.shape[0], 1), 5.0)

    model = TensorDictModule(Real(), in_keys=[K.GRASP_WINDOW], out_keys=[K.MERGE_REWARD])
    s = TrainingSampler(data, mix={SampleType.GOAL: 1.0, SampleType.HINDSIGHT: 1.0}, seed=0)
    n_succ = int(data["next", K.GRASP_SUCCESS].sum())
    assert s.apply_confident_learning(model, threshold=0.7, max_samples=1000) == n_succ
    b = s.sample(20)  # no goal left: all hindsight now
    assert (b[K.SAMPLE_TYPE] == SampleType.HINDSIGHT).all()


def test_sampler_state_restores_every_stream_and_reseed_restarts_them(data):
    """A sampler restored from its state_dict draws what the saved one would have drawn, index
    draws and every type's transform (a killed offline phase resumes on the same samples);
    ``reseed`` restarts all of them as a sampler built with that seed."""
    mix = {"hindsight": 1.0, "augmented_hindsight": 1.0, "grasp_jiggle": 1.0}
    a = TrainingSampler(data, mix=mix, seed=0)
    a.sample(12)  # the streams move on
    b = TrainingSampler(data, mix=mix, seed=9)
    b.load_state_dict(a.state_dict())
    x, y = a.sample(12), b.sample(12)
    for key in (K.TARGET_WINDOW, K.GRASP_WINDOW, K.SAMPLE_TYPE):
        torch.testing.assert_close(x[key], y[key])
    b.reseed(0)
    fresh, again = TrainingSampler(data, mix=mix, seed=0).sample(12), b.sample(12)
    torch.testing.assert_close(fresh[K.TARGET_WINDOW], again[K.TARGET_WINDOW])
    assert not torch.equal(again[K.TARGET_WINDOW], a.sample(12)[K.TARGET_WINDOW])


def test_sampler_half_turn_set_later_draws_what_a_sampler_built_with_it_draws(data):
    """``set_half_turn`` (train.offline_half_turn) is the same as building the transforms with
    ``half_turn``: the same draws, seed for seed, for the types there and those added later."""
    mix = {"hindsight": 1.0, "augmented_hindsight": 1.0}
    built = TrainingSampler(data, mix=mix, seed=0, transform_options={t: {"half_turn": 0.5} for t in SampleType})
    later = TrainingSampler(data, mix=mix, seed=0)
    later.set_half_turn(0.5)
    for s in (built, later):
        s.set_mix({**mix, "other_grasp": 1.0})
    a, b = built.sample(24), later.sample(24)
    for key in (K.GRASP_WINDOW, K.PLACE_WINDOW, K.TARGET_WINDOW):
        torch.testing.assert_close(a[key], b[key])
    unturned = TrainingSampler(data, mix={**mix, "other_grasp": 1.0}, seed=0).sample(24)
    assert not torch.equal(unturned[K.GRASP_WINDOW], b[K.GRASP_WINDOW])
    with pytest.raises(ValueError, match="half_turn must be a share"):
        later.set_half_turn(1.5)


def test_sampler_set_mix_reweights_and_adds_types(data):
    s = TrainingSampler(data, mix={"hindsight": 1.0, "goal": 1.0, "other_grasp": 1.0}, seed=0)
    s.set_mix({"other_grasp": 3.0, "hindsight": 1.0})  # goal left out: 0
    b = s.sample(40)
    counts = torch.bincount(b[K.SAMPLE_TYPE], minlength=len(SampleType)).tolist()
    assert counts[SampleType.OTHER_GRASP] == 30 and counts[SampleType.HINDSIGHT] == 10 and counts[SampleType.GOAL] == 0
    valid = b[PLACE_VALID].flatten()
    m = (b[K.SAMPLE_TYPE] == SampleType.OTHER_GRASP) & valid
    torch.testing.assert_close(b[K.LOG_P][m], torch.full((int(m.sum()), 1), math.log(float(m.sum()) / float(valid.sum()))))
    # a type the sampler lacks gets its transform, seeded after the others: the one a sampler built
    # with it would have had, while the old types keep their streams
    s.set_mix({"turn_jiggle": 1.0, "hindsight": 1.0})
    built = TrainingSampler(data, mix={"hindsight": 1.0, "goal": 1.0, "other_grasp": 1.0, "turn_jiggle": 1.0}, seed=0)
    built.set_mix({"turn_jiggle": 1.0, "hindsight": 1.0})
    built.generator.set_state(s.generator.get_state())  # the same index draws; s has drawn a batch before
    a, b = s.sample(20), built.sample(20)
    assert int((a[K.SAMPLE_TYPE] == SampleType.TURN_JIGGLE).sum()) == 10
    torch.testing.assert_close(a[K.TARGET_WINDOW], b[K.TARGET_WINDOW])
    with pytest.raises(ValueError, match="unknown sample type 'not_a_type'"):
        s.set_mix({"not_a_type": 1.0})
    with pytest.raises(ValueError, match="at least one type with a positive weight"):
        s.set_mix({"hindsight": 0.0})
    with pytest.raises(ValueError, match="numbers >= 0"):
        s.set_mix({"hindsight": -1.0})
