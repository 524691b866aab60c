"""PickPlaceEnv: specs (unbatched, SerialEnv, ParallelEnv), oracle, safety, determinism, resets."""
import functools
import math

import numpy as np
import pytest
import torch
from torchrl.envs import ParallelEnv, SerialEnv
from torchrl.envs.utils import check_env_specs

from torchrl_pp import keys as K
from torchrl_pp.envs import OraclePolicy, PickPlaceEnv
from torchrl_pp.envs.goals import GoalObject
from torchrl_pp.envs.pick_place_env import OBJECTS_PUT_BACK


def make_env(**kw):
    kw.setdefault("num_objects", 3)
    kw.setdefault("noise", False)
    kw.setdefault("seed", 0)
    return PickPlaceEnv(**kw)


@pytest.fixture(scope="module")
def env():
    return make_env(goal_mode="random")


def test_check_env_specs_unbatched(env):
    check_env_specs(env, seed=0)


def test_oracle_isolated_pick_place_and_bin_swap(env):
    env.configure(num_objects=3, goal_mode="random")
    env.set_seed(1)
    td = env.rollout(5, OraclePolicy(), break_when_any_done=False)
    nxt = td["next"]
    assert nxt[K.REWARD].shape == (5, 1)
    assert nxt[K.GRASP_SUCCESS][:3].all() and nxt[K.PLACE_SUCCESS][:3].all() and nxt[K.ACTION_SAFE].all()
    err = nxt[K.PLACE_ERROR_MM][:3, 0]
    assert torch.isfinite(err).all() and err.max() < 3.0, err
    assert (nxt[K.PLACE_ERROR_DEG][:3, 0] < 3.0).all()
    assert not nxt[K.TOPPLED].any()
    # the grasp bin is empty after three actions: roles swap, a new place-bin episode starts
    episodes = nxt[K.BIN_EPISODE].tolist()[:4]  # ids base + k, base a multiple of 2**32 drawn at the reset
    assert episodes[0] % 2**32 == 0 and [e - episodes[0] for e in episodes] == [0, 0, 0, 1]
    assert nxt[K.BIN_STEP].tolist()[:4] == [0, 1, 2, 0]
    assert nxt["grasp_bin"].tolist()[:4] == [0, 0, 0, 1]
    # result image = the place bin after the action = next step's place image (no put-back here)
    torch.testing.assert_close(nxt[K.RESULT_IMAGE][0], td[K.PLACE_IMAGE][1])
    assert (nxt[K.OBJECT_ID][:3] >= 0).all()


def test_unsafe_action_is_refused(env):
    td = env.reset()
    td[K.GRASP_POSE] = torch.tensor([0.115, 0.0, 0.02, 0.0])  # jaws outside the grasp bin
    td[K.GRASP_PRIMITIVE] = torch.tensor(3)
    td[K.PLACE_POSE] = torch.tensor([0.0, 0.0, 0.02, 0.0])
    before = env.object_poses()
    out = env.step(td)["next"]
    assert not out[K.ACTION_SAFE].item() and out[K.REWARD].item() == 0.0
    assert env.object_poses() == before
    torch.testing.assert_close(out[K.GRASP_IMAGE], td[K.GRASP_IMAGE])


def test_bad_input_raises_one_line(env):
    td = env.reset()
    td = OraclePolicy()(td)
    bad = td.clone()
    bad[K.GRASP_POSE] = torch.tensor([math.nan, 0.0, 0.02, 0.0])
    with pytest.raises(ValueError, match="finite"):
        env.step(bad)
    bad = td.clone()
    bad[K.GRASP_PRIMITIVE] = torch.tensor(7)
    with pytest.raises(ValueError, match="grasp_primitive") as e:
        env.step(bad)
    assert "\n" not in str(e.value)
    with pytest.raises(ValueError, match="goal_mode"):
        env.configure(goal_mode="dream")


def test_layout_goal_and_symmetric_error(env):
    env.configure(num_objects=1, goal_mode="random", object_set="primitives")
    env.set_seed(2)
    env.reset()
    name = env.object_poses(0)[0][0]
    # demonstrate a goal with that object type, then reset with the same seed: same object
    env.configure(goal_mode="layout", layouts=[[GoalObject(name, 0.03, -0.02, 0.3)]])
    env.set_seed(2)
    td = env.reset()
    spec = next(o for o in env.catalogue if o.name == name)
    assert td[K.GOAL_IMAGE][0, 20:90, 20:90].max() == pytest.approx(spec.height, abs=2e-4)
    assert td[K.PLACE_IMAGE][0, 20:90, 20:90].max() < 1e-6  # the place bin itself is empty
    out = env.step(OraclePolicy()(td))["next"]
    assert out[K.OBJECT_ID].item() == [o.name for o in env.catalogue].index(name)
    assert out[K.PLACE_ERROR_MM].item() < 1.5 and out[K.PLACE_ERROR_DEG].item() < 1.5
    env.configure(goal_mode="random", layouts=[])


def test_same_seed_same_images_and_poses():
    a, b = make_env(seed=7, noise=True, num_objects=4), make_env(seed=7, noise=True, num_objects=4)
    ra = a.rollout(3, OraclePolicy(), break_when_any_done=False)
    rb = b.rollout(3, OraclePolicy(), break_when_any_done=False)
    for key in (K.GRASP_IMAGE, K.PLACE_IMAGE, K.GOAL_IMAGE, ("next", K.RESULT_IMAGE), K.GRASP_POSE, K.PLACE_POSE):
        assert torch.equal(ra[key], rb[key]), key
    assert a.object_poses() == b.object_poses()
    # a reset with the same seed reproduces the first observation
    a.set_seed(7)
    assert torch.equal(a.reset()[K.GRASP_IMAGE], ra[K.GRASP_IMAGE][0])
    c = make_env(seed=8, noise=True, num_objects=4)
    assert not torch.equal(c.reset()[K.GRASP_IMAGE], ra[K.GRASP_IMAGE][0])


def test_serial_env_specs_and_configure():
    env = SerialEnv(2, make_env)
    try:
        check_env_specs(env, seed=0)
        env.configure(num_objects=2)
        td = env.reset()
        assert td[K.GRASP_IMAGE].shape == (2, 1, 110, 110)
        out = env.step(OraclePolicy()(td))["next"]
        assert out[K.GRASP_SUCCESS].all()
    finally:
        env.close()


def test_parallel_env_specs_and_oracle():
    # spawn (not fork): a forked SAPIEN/Vulkan context deadlocks
    env = ParallelEnv(2, functools.partial(PickPlaceEnv, num_objects=3, noise=False, seed=0))
    try:
        check_env_specs(env, seed=0)
        env.configure(object_set="screws", num_objects=4)
        td = env.reset()
        out = env.step(OraclePolicy()(td))["next"]
        assert out[K.GRASP_SUCCESS].all(), out[K.GRASP_SUCCESS]
        assert (out[K.OBJECT_ID] == 0).all()  # the screws set has one type
    finally:
        env.close()


def test_oracle_in_clutter_places_only_seated_objects_on_the_goal():
    """In a 25-object pile the oracle puts toppled goal-type objects last and clears goal slots.

    Before this rule it grasped the goal's type even when it lay on its side, and its clutter
    placements were off by ~20 mm (median) and ~47 mm (mean); a precise upper bound needs the
    median within a few millimetres.
    """
    from torchrl_pp.eval.placement import placement_experiment

    env = PickPlaceEnv(num_objects=25, goal_mode="random", seed=10_000)
    r = placement_experiment(env, OraclePolicy(), episodes=8, max_steps=24)
    assert r["translation_mm"]["n"] >= 6
    assert r["translation_mm"]["median"] < 5.0
    assert r["toppled"] <= 2


def test_clear_place_bin_keeps_the_clutter_in_the_grasp_bin_and_each_place_in_an_empty_bin():
    """The paper's clutter is the grasp bin's. Without clearing, the objects placed earlier pile up
    in the place bin round the next goal's slot, and the oracle's exact plans (0.3 mm) landed
    10.7 mm off on release in the 25-object evaluation."""
    env = PickPlaceEnv(num_objects=25, goal_mode="random", seed=10_000, noise=False, clear_place_bin=True)
    try:
        td, pol, release = env.reset(), OraclePolicy(), []
        empty, episode = td[K.PLACE_IMAGE].clone(), int(td[K.BIN_EPISODE])
        for i in range(30):
            td = env.step(pol(td))
            if np.isfinite(float(td["next", K.PLACE_ERROR_MM])):
                release.append(env.last_diag["release_mm"])
            td = env.step_mdp(td)
            assert not env.cell.objects_in(env.place_bin)
            assert len(env.cell.objects_in(env.grasp_bin)) == 25
            assert env.grasp_bin == 0  # the bins never swap
            # an emptied place bin begins the next episode: base + k, one more at most per action
            assert episode <= int(td[K.BIN_EPISODE]) <= episode + i + 1
            assert float((td[K.PLACE_IMAGE] - empty).abs().max()) < 0.002  # the next place image shows it empty
        assert release and max(release) < 1.0
        assert int(td[OBJECTS_PUT_BACK]) < 30  # the cleared objects are not counted as strays
        # without clearing, the placed object stays in the place bin (a fixed scene the oracle grasps)
        env.configure(clear_place_bin=False)
        env.set_seed(10_000)
        td = env.step(pol(env.reset()))
        assert bool(td["next", K.GRASP_SUCCESS]) and bool(td["next", K.PLACE_SUCCESS])
        assert float(td["next", K.PLACE_ERROR_MM]) < 3.0
        assert len(env.cell.objects_in(env.place_bin)) == 1 and len(env.cell.objects_in(env.grasp_bin)) == 24
    finally:
        env.close()


def test_the_tilt_of_the_grasped_object_before_its_grasp_is_recorded():
    """In 25-object clutter every toppled placement measured came from an object that lay on a side
    in the pile before its grasp; the evaluation reports that count from this record."""
    import sapien

    env = make_env(num_objects=1, goal_mode="random", seed=3)
    try:
        env.configure(spawn_ids=("cuboid",))
        td = env.reset()
        td = env.step_mdp(env.step(OraclePolicy()(td)))
        assert env.last_diag["grasp"] and abs(env.last_diag["grasp_tilt_deg"]) < 2.0  # lying flat
        obj = env.cell.objects[0]  # now in the new grasp bin: roll it onto a side about its long axis
        obj.entity.set_pose(obj.entity.pose * sapien.Pose(q=[math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0]))
        env.cell.settle()
        td.update(env.set_goal([("cuboid", 0.0, 0.0, 0.0)]))
        env.step(OraclePolicy()(td))
        assert env.last_diag["grasp"] and abs(env.last_diag["grasp_tilt_deg"] - 90.0) < 5.0
    finally:
        env.close()


def test_isolation_placement_cycles_through_the_object_types():
    """With one object, one scene carries the same object back and forth; ``types`` gives each
    episode a fresh object of the next type (the first evaluations measured one type only)."""
    from torchrl_pp.eval.placement import placement_experiment

    env = PickPlaceEnv(num_objects=1, goal_mode="random", seed=10_000)
    try:
        same = placement_experiment(env, OraclePolicy(), episodes=4, max_steps=8)
        assert len(same["per_type_mm"]) == 1
        r = placement_experiment(env, OraclePolicy(), episodes=4, max_steps=16, types=[0, 1, 2, 3], seed=10_000)
        names = [env.catalogue[i].name for i in range(4)]
        assert sorted(r["per_type_mm"]) == sorted(names) == sorted(r["per_type_deg"]) == sorted(r["per_type_chance_deg"])
        # a blind orientation's mean error: 90 deg over the symmetry order, 0 for a continuous symmetry
        for i in range(4):
            o = env.catalogue[i]
            assert r["per_type_chance_deg"][o.name] == pytest.approx(90.0 / o.symmetry if o.symmetry else 0.0)
        assert r["translation_mm"]["median"] < 1.0
        # one raw record per scored placement, in order, matching the summary statistics
        assert [p["type"] for p in r["placements"]] == names
        assert np.median([p["translation_mm"] for p in r["placements"]]) == pytest.approx(r["translation_mm"]["median"])
        assert np.mean([p["rotation_deg"] for p in r["placements"]]) == pytest.approx(r["rotation_deg"]["mean"])
        env.reset()
        assert env.spawn_ids == ()  # restored for the next experiment
    finally:
        env.close()


def test_respawn_replaces_the_objects_at_bin_swaps():
    """Without a respawn, a one-object run carries one object type back and forth for ever; the
    shipped `paper` model trained that way (one type in its 1,500-action isolation stage)."""
    from torchrl_pp.config.recipe import load_recipe
    from torchrl_pp.training.trainer import make_env as make_training_env

    def types_over_swaps(respawn_every):
        env = make_env(num_objects=1, goal_mode="random", respawn_every=respawn_every, seed=3)
        try:
            td, pol, types, episodes = env.reset(), OraclePolicy(), [], set()
            for _ in range(4):
                td = env.step(pol(td))["next"]
                assert len(env.cell.objects) == 1  # a respawn takes the old object out of the scene
                types.append(env.cell.objects[0].catalogue_id)
                episodes.add(int(td[K.BIN_EPISODE]))
            assert len(episodes) == 4  # the oracle moved the object every time: one bin swap per action
            return set(types)
        finally:
            env.close()

    assert len(types_over_swaps(0)) == 1
    assert len(types_over_swaps(1)) >= 2
    with pytest.raises(ValueError, match="respawn_every"):
        PickPlaceEnv(respawn_every=-1)
    # training turns it on by default
    cfg = load_recipe("quickstart").to_dict()
    train_env = make_training_env(cfg, seed=0)
    try:
        assert train_env.base_env.respawn_every == 1
    finally:
        train_env.close()


def test_placement_error_splits_into_plan_and_release():
    """An oracle whose place is moved 5 mm: the plan's own error is those 5 mm, the release adds little."""
    from torchrl_pp.eval.placement import placement_experiment

    class Shifted(OraclePolicy):
        def forward(self, td):
            td = super().forward(td)
            td[K.PLACE_POSE][0] += 0.005
            return td

    env = PickPlaceEnv(num_objects=1, goal_mode="random", seed=10_000)
    try:
        r = placement_experiment(env, Shifted(), episodes=3, max_steps=12, types=[0, 1, 2], seed=10_000)
        assert r["plan_translation_mm"]["n"] == 3
        assert abs(r["plan_translation_mm"]["mean"] - 5.0) < 0.5
        assert abs(r["translation_mm"]["mean"] - 5.0) < 1.0
        assert r["release_mm"]["mean"] < 1.0
        assert r["grasped_on_side"] == 0 and all(abs(p["grasp_tilt_deg"]) < 5.0 for p in r["placements"])
        assert r["upright_translation_mm"]["n"] == 3 - r["toppled"]
    finally:
        env.close()


def test_the_oracle_places_screws_exactly_onto_their_goal():
    """A screw rests tilted on its head and tip; measured at its centre against the goal copy's centre,
    the oracle's exact placements read a fraction of a millimetre (0.83 mm with goal copies laid flat)."""
    env = PickPlaceEnv(object_set="screws", num_objects=1, goal_mode="random", seed=10_000, clear_place_bin=True)
    try:
        td, errs = env.reset(), []
        while len(errs) < 4:
            td = env.step(OraclePolicy()(td))
            if np.isfinite(env.last_diag["err_mm"]):
                errs.append(env.last_diag["err_mm"])
            td = td["next"]
        assert max(errs) < 0.5, errs
    finally:
        env.close()


def test_a_guarded_place_searches_into_a_hole_it_missed():
    """The oracle's place into the square hole moved 2 mm (the hole's clearance is 1 mm): the paper's
    place leaves the cube on the board's rim; the guarded place (``place_search``), told the cube
    rests as high as it lay (``place_rise`` 0), stops 10 mm above that, searches and sets it in.
    Told nothing (no ``place_rise``), it does not search."""
    from torchrl_pp.envs.objects import make_object_set
    from torchrl_pp.envs.peg_board import PegBoard

    cat = make_object_set("primitives")
    board = PegBoard(cat)
    hole = board.hole("square")

    def insert(place_search, rise):
        env = PickPlaceEnv(object_set=cat, num_objects=1, goal_mode="layout", layouts=[board.goal_layout("square")],
                           noise=False, seed=3, place_search=place_search)
        try:
            env.configure(spawn_ids=[[o.name for o in cat].index("cube")])
            env.cell.fixtures = [board]
            td = env.reset()
            place = td[K.ORACLE_PLACE_POSE].clone()
            place[0] += 0.002
            action = {K.GRASP_POSE: td[K.ORACLE_GRASP_POSE], K.GRASP_PRIMITIVE: td[K.ORACLE_GRASP_PRIMITIVE],
                      K.PLACE_POSE: place}
            if rise is not None:
                action[K.PLACE_RISE] = torch.tensor([rise])
            td.update(action)
            env.step(td)
            (pose,) = [p[2:] for p in env.object_poses(1) if p[0] == "cube"]
            return board.in_hole(hole, pose), env.last_diag
        finally:
            env.close()

    plain, d = insert(0.0, 0.0)
    assert not plain and "search_probes" not in d
    inserted, d = insert(0.0028, 0.0)
    assert inserted and d["search_found"] and 1 <= d["search_probes"] <= 47, d
    assert 8.0 < d["contact_above_mm"] < 11.0  # the board's 10 mm
    blind, d = insert(0.0028, None)
    assert not blind and d["search_probes"] == 0 and d["search_found"] is None and math.isnan(d["contact_above_mm"])
    with pytest.raises(ValueError, match="place_search"):
        PickPlaceEnv(place_search=0.05)


def test_the_look_under_the_hand_sets_back_another_object_than_the_goals():
    """``reject_mismatch`` and ``reject_height``: the goal shows a cube. A grasped cylinder's silhouette
    from below is not the cube's; a triangular prism lying on its side has the cube's 40 x 40 mm
    underside, but stands 35 mm at its ridge, not 40: both are set back into the grasp bin and nothing
    is placed (``grasp_rejected``), while a grasped cube is placed on its goal. Without the look it
    is a ValueError."""
    from torchrl_pp.envs.objects import make_object_set

    cat = make_object_set("primitives")
    names = [o.name for o in cat]
    env = PickPlaceEnv(object_set=cat, num_objects=1, goal_mode="layout", layouts=[[GoalObject("cube", 0.0, 0.0, 0.3)]],
                       noise=False, seed=3, fine_images=3, in_hand_look=True, reject_mismatch=0.04, reject_height=0.003)
    try:
        for held, by in (("cylinder", "silhouette"), ("triangular_prism", "height"), ("cube", None)):
            env.configure(spawn_ids=[names.index(held)])
            td = env.reset()
            grasp_bin, place_bin = env.grasp_bin, 1 - env.grasp_bin
            td = OraclePolicy()(td)
            td[K.PLACE_POSE][:2] = 0.0  # onto the goal's cube (the oracle puts another object at a free spot)
            out = env.step(td)["next"]
            d, rejected = env.last_diag, by is not None
            assert out[K.GRASP_SUCCESS].item() and out[K.OBJECT_ID].item() == names.index(held)
            assert out[K.GRASP_REJECTED].item() is rejected and d["rejected"] is rejected, d
            assert [p[0] for p in env.object_poses(grasp_bin if rejected else place_bin)] == [held]
            assert d["goal_height_mm"] == pytest.approx(40.0, abs=1.0)
            height_off = abs(d["look_height_mm"] - d["goal_height_mm"])
            if by == "silhouette":
                assert d["look_mismatch"] > 0.04
            elif by == "height":  # the silhouette alone would have let it through
                assert d["look_mismatch"] < 0.04 and height_off > 3.0
            else:
                assert d["look_mismatch"] < 0.04 and height_off < 1.5 and out[K.PLACE_ERROR_MM].item() < 2.0
            if rejected:
                assert not out[K.PLACE_SUCCESS].item() and not env.object_poses(place_bin)
        check_env_specs(env, seed=0)  # the key is in the specs with the option on (and only then)
    finally:
        env.close()
    plain = make_env(num_objects=1)
    assert K.GRASP_REJECTED not in plain.observation_spec.keys()
    plain.close()
    for option in (dict(reject_mismatch=0.04), dict(reject_height=0.003)):
        with pytest.raises(ValueError, match="in_hand_look"):
            PickPlaceEnv(**option)
    with pytest.raises(ValueError, match="reject_mismatch"):
        PickPlaceEnv(in_hand_look=True, reject_mismatch=1.5)
    with pytest.raises(ValueError, match="reject_height"):
        PickPlaceEnv(in_hand_look=True, reject_height=-0.001)


def test_the_guarded_places_search_points_and_pad_heights():
    """The spiral leaves no point of its disc more than 0.7 mm from a probe (the hole's 1 mm clearance
    takes an object within 1 mm); the pads' height reads the plate beside a hole, not the hole. Both
    docstrings' examples run."""
    import doctest

    from torchrl_pp import geometry
    from torchrl_pp.envs import gripper

    pts = np.array([(0.0, 0.0)] + gripper.spiral_offsets(0.0028))
    assert np.hypot(*pts.T).max() <= 0.0028 + 1e-9
    grid = np.stack(np.meshgrid(*[np.linspace(-0.0028, 0.0028, 57)] * 2), -1).reshape(-1, 2)
    grid = grid[np.hypot(*grid.T) <= 0.0028]
    nearest = np.hypot(*(grid[:, None] - pts[None]).transpose(2, 0, 1)).min(1)
    assert nearest.max() < 0.0007
    for module, f in ((geometry, geometry.pad_floor_height), (gripper, gripper.spiral_offsets)):
        runner = doctest.DocTestRunner()
        for t in doctest.DocTestFinder().find(f, module=module, globs=dict(vars(module))):
            runner.run(t)
        assert runner.failures == 0 and runner.tries > 0


def test_spread_oracle_grasps_move_along_the_object_and_still_hold_it():
    """``oracle_grasp_spread``: the oracle (the bootstrap's given grasping policy) grasps at varied points of the
    object rather than at the faces' centre, and its grasps still lift the object; training passes the recipe's
    ``exploration.bootstrap_grasp_spread`` on."""
    from torchrl_pp.config.recipe import load_recipe
    from torchrl_pp.training.trainer import make_env as make_training_env

    def offsets_and_grasps(spread):
        env = make_env(num_objects=3, goal_mode="random", seed=5, oracle_grasp_spread=spread)
        try:
            td, pol, offsets, held = env.reset(), OraclePolicy(), [], []
            for _ in range(8):
                gx, gy, gz = (float(v) for v in td[K.ORACLE_GRASP_POSE][:3])
                if gz < 0.2:  # a grasp (not the oracle's "nothing graspable" pose): its distance to the nearest centre
                    offsets.append(min(math.hypot(gx - x, gy - y) for x, y, *_ in
                                       (env.cell.bin_pose(o, env.grasp_bin) for o in env.cell.objects_in(env.grasp_bin))))
                    td = env.step(pol(td))
                    held.append(bool(td["next", K.GRASP_SUCCESS]))
                else:
                    td = env.step(pol(td))
                td = td["next"]
            return np.array(offsets), held
        finally:
            env.close()

    centred, _ = offsets_and_grasps(0.0)
    spread, held = offsets_and_grasps(1.0)
    assert np.median(centred) < 0.003 and np.median(spread) > 0.004, (centred, spread)
    assert len(held) >= 5 and sum(held) >= 0.6 * len(held), held
    with pytest.raises(ValueError, match="oracle_grasp_spread"):
        PickPlaceEnv(oracle_grasp_spread=1.5)
    train_env = make_training_env(load_recipe("quickstart", ["exploration.bootstrap_grasp_spread=0.5"]).to_dict(), seed=0)
    try:
        assert train_env.base_env.oracle_grasp_spread == 0.5
    finally:
        train_env.close()
