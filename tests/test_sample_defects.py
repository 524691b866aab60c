"""The training samples mean what the paper's §III-C says, on real simulator transitions.

Each test here pins one way in which samples drawn from a store of SAPIEN transitions could
contradict the paper: a further-hindsight positive that does not show the placed object, a
transition key that repeats, jiggles without near misses, eq. 1's p(i) over the wrong
population, goals with nothing to place, refused actions taken as failed grasps, and a run
that stores more than its total.
"""
import math

import pytest
import torch

pytest.importorskip("sapien")

from torchrl_pp import geometry  # noqa: E402
from torchrl_pp import keys as K  # noqa: E402
from torchrl_pp.data.buffer import TrainingSampler, TransitionStore  # noqa: E402
from torchrl_pp.envs import PickPlaceEnv  # noqa: E402
from torchrl_pp.keys import SampleType  # noqa: E402
from torchrl_pp.policy.exploration import RandomPickPlacePolicy  # noqa: E402
from torchrl_pp.data.samples import (  # noqa: E402
    PLACE_VALID,
    AugmentedHindsightSample,
    FurtherHindsightSample,
    GoalSample,
    HindsightSample,
    TransitionIndex,
    jiggle_poses,
)

ORACLE = (K.ORACLE_GRASP_POSE, K.ORACLE_GRASP_PRIMITIVE)


def collect(env, steps: int, *, seed: int = 0, share: float = 0.8):
    """``steps`` actions of oracle grasps (a ``share`` of them; random ones otherwise) and random places."""
    policy = RandomPickPlacePolicy(grasp_from=ORACLE, grasp_from_share=share, seed=seed)
    return env.rollout(steps, policy, break_when_any_done=False)  # starts with a reset


@pytest.fixture(scope="module")
def real():
    """Two runs of one env (a reset between them, as at a curriculum stage) and a second env with
    the same seed (as a worker of a multi-process collector): 3 objects, the depth noise on."""
    env = PickPlaceEnv(num_objects=3, seed=3)
    first = collect(env, 90, seed=0)
    second = collect(env, 40, seed=1)
    other = collect(PickPlaceEnv(num_objects=3, seed=3), 40, seed=0)
    data = torch.cat([first, second, other])
    data["run"] = torch.cat([torch.full((len(first),), 0), torch.full((len(second),), 1),
                             torch.full((len(other),), 2)])
    return data


def crop(images, poses):
    return geometry.crop_windows(images.float(), poses.float())


def test_transition_keys_are_unique_across_resets_and_envs(real):
    ep, st = real["next", K.BIN_EPISODE], real["next", K.BIN_STEP]
    keys = set(zip(ep.tolist(), st.tolist()))
    assert len(keys) == len(real)
    # an episode id never spans two resets or two envs
    for e in ep.unique():
        assert real["run"][ep == e].unique().numel() == 1


def test_further_hindsight_positives_show_the_placed_object(real):
    """A positive is the object placed by an action seen in a later state of the same place bin."""
    tr = FurtherHindsightSample(source=real, seed=0)
    tr.partner_key = "partner"
    nxt = real["next"]
    ep, st = nxt[K.BIN_EPISODE], nxt[K.BIN_STEP]
    valid_any = torch.zeros(len(real), dtype=torch.bool)
    for _ in range(5):
        out = tr(real.clone())
        valid = out[PLACE_VALID].flatten()
        valid_any |= valid
        j = out["partner"]
        assert (real["run"][j[valid]] == real["run"][valid]).all(), "a partner from another env or reset"
        assert (ep[j[valid]] == ep[valid]).all() and (st[j[valid]] > st[valid]).all()
        # the target shows the object as the action's own result did, at its place pose
        result = crop(nxt[K.RESULT_IMAGE][valid], real[K.PLACE_POSE][valid])
        before = crop(real[K.PLACE_IMAGE][valid], real[K.PLACE_POSE][valid])
        placed = ((result - before)[:, 0] > 0.003)
        same = ((out[K.TARGET_WINDOW][valid] - result).abs()[:, 0] < 0.003) & placed
        assert (placed.flatten(1).sum(1) >= 16).all()  # an object, not a few pixels at the window's edge
        assert (same.flatten(1).sum(1) >= 0.5 * placed.flatten(1).sum(1)).all()
    assert valid_any.any()
    # the object taken away before every later step (a person, a put-back): no positive is left
    for i in torch.nonzero(valid_any).flatten()[:8].tolist():
        gone = real.clone()
        later = (ep == ep[i]) & (st > st[i])
        gone["next", K.RESULT_IMAGE][later] = real[K.PLACE_IMAGE][i]
        out = FurtherHindsightSample(source=gone, seed=0)(gone[i:i + 1].clone())
        assert not out[PLACE_VALID].any()
    # the index offers no source whose own result shows nothing new at the place pose
    index = TransitionIndex(real).refresh()
    assert not (tr.eligible(index) & ~index.placed).any()


def test_an_emptied_place_bin_begins_a_new_episode():
    """With the place bin emptied after every action, no later state shows an earlier placement."""
    env = PickPlaceEnv(num_objects=3, seed=1, clear_place_bin=True)
    data = collect(env, 12, seed=0, share=1.0)
    ok = data["next", K.GRASP_SUCCESS].flatten()
    assert ok.sum() >= 4
    ep = data["next", K.BIN_EPISODE]
    assert ep[ok].unique().numel() == int(ok.sum())
    out = FurtherHindsightSample(source=data, seed=0)(data.clone())
    assert not out[PLACE_VALID].any()


def test_augmented_hindsight_can_draw_near_misses(real):
    """The paper: jiggles of at least 1 mm *or* 3 deg. The options give pure turns and small moves; the
    default stays the authors' draws (every jiggle moves and turns), which measured better."""
    big = real[torch.arange(len(real)).repeat(6)]
    out = AugmentedHindsightSample(turn_only=1 / 3, move_only=1 / 3, log_uniform=True, jiggle_key="jiggle",
                                   seed=0)(big.clone())
    jig = out["jiggle"]
    move_mm = jig[:, :2].norm(dim=1) * 1000
    turn_deg = jig[:, 2].abs().rad2deg()
    assert ((move_mm >= 1.0) | (turn_deg >= 3.0)).all()
    near = (move_mm < 5) & (turn_deg <= 30)
    assert float(near.float().mean()) > 0.1
    pure_turn = (move_mm == 0) & (turn_deg <= 10)
    assert float(pure_turn.float().mean()) > 0.03  # centred but turned by a few degrees
    pure_move = (turn_deg == 0) & (move_mm < 5)
    assert float(pure_move.float().mean()) > 0.03
    # both kinds of pair are cut at their jiggled pose, as every augmented-hindsight pair
    torch.testing.assert_close(out[K.TARGET_WINDOW], crop(big["next", K.RESULT_IMAGE],
                                                          jiggle_poses(big[K.PLACE_POSE], jig)))
    default = AugmentedHindsightSample(jiggle_key="jiggle", seed=0)(big.clone())["jiggle"]
    assert (default[:, :2].abs() >= 0.001 - 1e-7).all() and (default[:, 2].abs() >= 0.06 - 1e-7).all()


def test_log_p_is_the_share_among_place_valid_samples(real, tmp_path):
    store = TransitionStore(tmp_path / "store", capacity=1000)
    store.extend(real.exclude("run"))
    sampler = TrainingSampler(store.buffer, seed=0)
    b = sampler.sample(128)
    valid = b[PLACE_VALID].flatten()
    assert not valid.all()  # grasp-only samples and failed grasps: the populations differ
    for t in SampleType:
        m = (b[K.SAMPLE_TYPE] == int(t)) & valid
        if m.any():
            expect = math.log(float(m.sum()) / float(valid.sum()))
            torch.testing.assert_close(b[K.LOG_P][m], torch.full((int(m.sum()), 1), expect))


def test_goals_show_something_to_place(real):
    """Only place results that show an object join the goal database: every goal after the first
    successful placement of a run shows one, and goal samples are drawn only from such goals."""
    goal = real[K.GOAL_IMAGE]
    shown = geometry.shows_object(goal)
    nxt = real["next"]
    for run in range(3):
        rows = torch.nonzero(real["run"] == run).flatten()
        placed = nxt[K.GRASP_SUCCESS].flatten()[rows]
        first = int(torch.nonzero(placed).flatten()[0])
        assert shown[rows[first + 1:]].all(), f"run {run}: a goal with nothing to place"
    index = TransitionIndex(real).refresh()
    elig = GoalSample().eligible(index)
    assert elig.any() and not (elig & ~shown).any()


def test_a_refused_action_is_no_failed_grasp():
    """An action refused for its place pose tried no grasp; nor did the oracle's placeholder."""
    env = PickPlaceEnv(num_objects=1, seed=0)
    td = env.reset()
    td["action"] = {"grasp_pose": td[K.ORACLE_GRASP_POSE].clone(),
                    "grasp_primitive": td[K.ORACLE_GRASP_PRIMITIVE].clone(),
                    "place_pose": torch.tensor([0.5, 0.5, 0.02, 0.0])}  # far outside the place bin
    out = env.step(td)
    assert not bool(out["next", K.ACTION_SAFE])
    empty = PickPlaceEnv(num_objects=0, seed=0)  # nothing to grasp: the oracle's placeholder
    e = empty.reset()
    e["action"] = {"grasp_pose": e[K.ORACLE_GRASP_POSE].clone(), "grasp_primitive": e[K.ORACLE_GRASP_PRIMITIVE].clone(),
                   "place_pose": e[K.ORACLE_PLACE_POSE].clone()}
    placeholder = empty.step(e)
    assert not bool(placeholder["next", K.ACTION_SAFE])
    data = torch.stack([out, placeholder])
    s = HindsightSample()(data.clone())
    assert not s[K.GRASP_VALID].any()
    # and the loss's grasp term does not see them
    from torchrl_pp.nets import NetConfig, make_training_graph
    from torchrl_pp.objectives.loss import PickPlaceLoss

    loss = PickPlaceLoss(make_training_graph(config=NetConfig(width=0.25)))
    assert float(loss(s.select(*loss.in_keys, strict=False))["loss_grasp"]) == 0.0


def test_audit_reads_a_store_and_counts_what_the_paper_asks(real, tmp_path, capsys):
    """`torchrl-pp audit` on a store of real transitions: shares, checks, keys and a picture sheet."""
    import json

    from torchrl_pp.cli.commands import main

    store = TransitionStore(tmp_path / "store", capacity=1000)
    store.extend(real.exclude("run"))
    assert main(["audit", str(tmp_path / "store"), "--batches", "2", "--batch-size", "96"]) == 0
    out = capsys.readouterr().out
    assert "further_hindsight" in out and "keys: unique" in out
    report = json.loads((tmp_path / "store" / "audit" / "audit.json").read_text())
    assert report["transitions"] == len(real) == report["unique_keys"]
    assert report["samples"] == 192 and 0 < report["place_valid"] < 192
    types = report["types"]
    assert abs(sum(t["share_of_batch"] for t in types.values()) - 1) < 1e-6
    assert abs(sum(t["share_of_place_valid"] for t in types.values()) - 1) < 1e-6
    fh = types["further_hindsight"]
    assert fh["positives"] > 0 and fh["show_object"] == fh["positives"]
    assert types["goal"]["goal_shows_object"] == types["goal"]["goals"] > 0
    aug = types["augmented_hindsight"]
    assert aug["differ"] == aug["negatives"] > 0
    other = types["other_grasp"]  # its negative is in the grasp window: another action's grasp
    assert other["differ"] == other["negatives"] > 0
    sheet = tmp_path / "store" / "audit" / "samples.png"
    assert sheet.stat().st_size > 1000
    # a store whose keys repeat (two resets of the old env numbering) says so
    dup = real.exclude("run").clone()
    dup["next", K.BIN_EPISODE] = dup["next", K.BIN_EPISODE] % 2**32
    bad = TransitionStore(tmp_path / "dup", capacity=1000)
    bad.extend(dup)
    assert main(["audit", str(tmp_path / "dup"), "--batches", "1", "--batch-size", "32"]) == 0
    assert "repeat another's" in capsys.readouterr().out


def test_audit_errors_name_the_problem(tmp_path, capsys):
    from torchrl_pp.cli.commands import main

    assert main(["audit", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "no transition store" in err and "run folder" in err and "Traceback" not in err
