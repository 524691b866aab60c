"""The sample types compose the way TorchRL's transforms do: in one buffer, mixed, over any batch shape."""
import math

import pytest
import torch
from torchrl.data import LazyMemmapStorage, LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs.transforms import Compose

from torchrl_pp import keys as K
from torchrl_pp.data.sample_mix import SampleMix
from torchrl_pp.keys import SampleType
from torchrl_pp.nets import NetConfig, make_training_graph
from torchrl_pp.objectives.loss import PickPlaceLoss
from torchrl_pp.data.samples import (
    PLACE_VALID,
    AugmentedHindsightSample,
    FurtherHindsightSample,
    HindsightSample,
    type_log_p,
)

from synthetic import make_synthetic_transitions


@pytest.fixture(scope="module")
def data():
    return make_synthetic_transitions(48, steps_per_episode=4, success_rate=0.75, seed=1)


def test_two_sample_types_stacked_in_one_buffer_refuse_with_the_fix(tmp_path, data):
    for stack in (Compose(HindsightSample(), AugmentedHindsightSample()), None):
        rb = TensorDictReplayBuffer(storage=LazyTensorStorage(64), batch_size=8)
        if stack is None:  # two append_transform calls
            rb.append_transform(HindsightSample()).append_transform(AugmentedHindsightSample())
        else:
            rb.append_transform(stack)
        rb.extend(data)
        with pytest.raises(ValueError, match="SampleMix"):
            rb.sample()


def test_sample_mix_in_a_buffer_gives_every_type_and_the_loss_corrects_it(data):
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(64), batch_size=30)
    rb.append_transform(SampleMix({"hindsight": 1, "further_hindsight": 1, "augmented_hindsight": 1},
                                  source=rb, seed=0))
    rb.extend(data)
    b = rb.sample()
    counts = torch.bincount(b[K.SAMPLE_TYPE], minlength=len(SampleType))
    assert counts[SampleType.HINDSIGHT] == counts[SampleType.FURTHER_HINDSIGHT] == counts[SampleType.AUGMENTED_HINDSIGHT] == 10
    assert "index" in b.keys()
    # each row is the sample of its own source transition: hindsight's target is that row's result window
    h = b[b[K.SAMPLE_TYPE] == SampleType.HINDSIGHT]
    src = data[h["index"]]
    torch.testing.assert_close(h[K.TARGET_WINDOW], HindsightSample()(src.clone())[K.TARGET_WINDOW])
    # no fixed log p(i): the loss takes the type's share among the place-valid samples (eq. 1 on by default)
    assert torch.isnan(b[K.LOG_P]).all()
    loss = PickPlaceLoss(make_training_graph(config=NetConfig(width=0.25)))
    z = torch.zeros(len(b))
    want = -type_log_p(b[K.SAMPLE_TYPE], b[PLACE_VALID]).flatten()
    torch.testing.assert_close(loss.corrected_logits(z, b), want)
    assert (want[b[PLACE_VALID].flatten()] > 0).all()


def test_sample_mix_errors_are_one_line(data):
    with pytest.raises(ValueError, match="source"):
        SampleMix({"further_hindsight": 1})
    with pytest.raises(ValueError, match="weights"):
        SampleMix({"hindsight": 0})
    with pytest.raises(ValueError, match="unknown sample type"):
        SampleMix({"hindsite": 1})


def test_a_single_type_alone_keeps_eq1s_correction_on(data):
    """A transform used without the sampler writes no fixed log p: the loss takes it from the batch."""
    s = AugmentedHindsightSample(seed=0)(data.clone())
    assert torch.isnan(s[K.LOG_P]).all()
    loss = PickPlaceLoss(make_training_graph(config=NetConfig(width=0.25)))
    y = loss.corrected_logits(torch.zeros(len(s)), s)
    valid = s[PLACE_VALID].flatten()
    torch.testing.assert_close(y[valid], torch.zeros(int(valid.sum())))  # one type: p = 1, log p = 0
    fixed = AugmentedHindsightSample(log_p=math.log(0.25), seed=0)(data.clone())
    torch.testing.assert_close(loss.corrected_logits(torch.zeros(len(s)), fixed), torch.full((len(s),), math.log(4)))


def test_any_leading_batch_shape(data, tmp_path):
    """A batched env's transitions ([N, envs]) go through the sample types and keep their shape."""
    pairs = data.reshape(24, 2)
    out = HindsightSample()(pairs.clone())
    assert out.batch_size == (24, 2) and out[K.TARGET_WINDOW].shape == (24, 2, 1, 32, 32)
    flat = HindsightSample()(data.clone())
    torch.testing.assert_close(out[K.TARGET_WINDOW].reshape(48, 1, 32, 32), flat[K.TARGET_WINDOW])
    storage = LazyMemmapStorage(32, scratch_dir=tmp_path / "s")
    rb = TensorDictReplayBuffer(storage=storage, batch_size=6)
    rb.extend(pairs)
    fh = FurtherHindsightSample(source=rb, seed=0)
    got = fh(rb.sample().clone())
    assert got[K.TARGET_WINDOW].shape[:2] == (6, 2) and got[PLACE_VALID].any()
    with pytest.raises(ValueError, match="batch dimension"):
        HindsightSample()(data[0].clone())


@pytest.mark.sim
def test_a_collector_with_a_batched_env_feeds_a_buffer_with_mixed_types(tmp_path):
    """Collector(..., replay_buffer=rb) with a SerialEnv of two cells stores [N, 2]; the mix samples it."""
    from torchrl.collectors import Collector
    from torchrl.envs import SerialEnv

    from torchrl_pp.envs import PickPlaceEnv
    from torchrl_pp.policy.exploration import RandomPickPlacePolicy

    env = SerialEnv(2, [lambda: PickPlaceEnv(num_objects=2, seed=0), lambda: PickPlaceEnv(num_objects=2, seed=1)])
    rb = TensorDictReplayBuffer(storage=LazyMemmapStorage(64, scratch_dir=tmp_path / "s"), batch_size=8)
    policy = RandomPickPlacePolicy(grasp_from=(K.ORACLE_GRASP_POSE, K.ORACLE_GRASP_PRIMITIVE), seed=0)
    collector = Collector(env, policy, frames_per_batch=16, total_frames=16, replay_buffer=rb,
                          auto_register_policy_transforms=False)
    for _ in collector:
        pass
    collector.shutdown()  # closes the env too
    assert len(rb) > 0
    rb.append_transform(SampleMix({"hindsight": 1, "further_hindsight": 1, "goal": 1}, source=rb, seed=0))
    b = rb.sample()
    assert b[K.SAMPLE_TYPE].numel() == b[K.PLACE_VALID].numel()
    assert set(b[K.SAMPLE_TYPE].flatten().tolist()) == {0, 1, 4}
