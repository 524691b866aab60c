"""The diagnostic scripts under scripts/diagnostics/ that read a run's buffer (no simulator)."""
from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import pytest
import torch

from torchrl_pp import keys as K
from torchrl_pp.data.buffer import TransitionStore
from torchrl_pp.nets import NetConfig, PickPlaceNets
from torchrl_pp.nets.model_io import save_model

from synthetic import make_synthetic_transitions
from test_nets import calibrated

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts" / "diagnostics"


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    """An untrained tiny model whose BatchNorm statistics were set on windows of the boxes' heights (as
    training would set them), so that its logits respond to the windows; weights from seed 0."""
    with torch.random.fork_rng():
        torch.manual_seed(0)
        nets = calibrated(PickPlaceNets(NetConfig(width=0.25)), seed=0, scale=0.03)
    return save_model(tmp_path_factory.mktemp("model") / "model.pt", nets, recipe={})


def load_script(name: str):
    spec = importlib.util.spec_from_file_location(name, SCRIPTS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def store_with_types(path: Path, n: int, seed: int) -> None:
    """Synthetic transitions whose ``object_id`` is a function of the grasped box: tall or flat."""
    td = make_synthetic_transitions(n, seed=seed)
    height = td[K.GRASP_POSE][:, 2]  # the box's height is its grasp height
    keep = (height - 0.025).abs() > 0.004  # no box at the border between the two types
    td = td[keep]
    td.set(("next", K.OBJECT_ID), (height[keep] > 0.025).long())
    TransitionStore(path, capacity=n).extend(td)


def test_type_probe_reads_a_type_the_windows_show(tmp_path, model):
    probe = load_script("embedding_type_probe")
    store_with_types(tmp_path / "train", 240, seed=0)
    store_with_types(tmp_path / "test", 120, seed=1)
    rows = probe.probe(model, [str(tmp_path / "train")], [str(tmp_path / "test"), f"{tmp_path / 'test'}:0:40"],
                       supervised=True, epochs=15, seed=0)
    assert rows["n"][0] > 80 and rows["n"][1] < rows["n"][0]  # the range reads only its part
    chance = rows["chance (most frequent type)"][0]
    assert 0.3 < chance < 0.7
    for name, shares in rows.items():  # every score is a share of its column's test grasps
        if name != "n":
            assert all(abs(a * n - round(a * n)) < 1e-4 for a, n in zip(shares, rows["n"])), (name, shares)
    # the boxes' heights are the window's pixel values: a CNN trained on the label must read them
    assert rows["supervised CNN on grasp window"][0] > max(0.85, chance + 0.2)
    assert rows["supervised CNN on place pair (before, result)"][0] > max(0.85, chance + 0.2)
    # so does a linear probe on the embeddings of an untrained net (its features are random, but they
    # respond to the windows' heights), on either held-out column
    chances = rows["chance (most frequent type)"]
    for name in ("z_g", "z_p", "z_g - z_p"):
        scores = rows[f"linear probe on {name}"]
        assert all(a > max(0.85, c + 0.2) for a, c in zip(scores, chances)), (name, scores, chances)


def test_pose_sensitivity_recuts_the_pair_and_reads_no_change_at_zero(tmp_path, model, monkeypatch):
    """Each perturbation re-cuts the pair at the pose turned or moved by exactly its amount; its row is
    the mean logit change from the executed pose and the share of pairs where the executed pose scores
    strictly higher (the logits move both ways for an untrained net); a zero perturbation is the
    executed pose itself (no change, never strictly higher)."""
    from torchrl_pp import geometry as geo

    sens = load_script("pose_sensitivity")
    TransitionStore(tmp_path / "buf", capacity=64).extend(make_synthetic_transitions(64, seed=3))
    poses, outputs, crop, graph_of = [], [], geo.crop_windows, sens.make_training_graph

    def recorded_crop(images, pose, *args, **kwargs):
        poses.append(pose.clone())
        return crop(images, pose, *args, **kwargs)

    def recorded_graph(nets):
        graph = graph_of(nets)

        def run(td):
            out = graph(td)
            outputs.append({"merge xi": out[K.MERGE_REWARD].flatten().clone(),
                            "place xi_p": out[K.PLACE_REWARD].flatten().clone()})
            return out
        return run

    monkeypatch.setattr(geo, "crop_windows", recorded_crop)
    monkeypatch.setattr(sens, "make_training_graph", recorded_graph)
    rows = sens.sensitivity(model, f"{tmp_path / 'buf'}:0:64", turns=(10,), moves=(2, 10), limit=40,
                            object_set="none")
    assert 0 < rows["n"] <= 40
    assert set(rows) == {"n", "turned 10 deg", "moved 2 mm", "moved 10 mm"}
    names = ["turned 10 deg", "moved 2 mm", "moved 10 mm"]
    # the executed pose, then each perturbation in turn: the place and the result window cut at one pose
    assert len(outputs) == 1 + len(names)
    cuts = poses[-2 * len(outputs):]
    assert all(torch.equal(a, b) for a, b in zip(cuts[0::2], cuts[1::2]))
    base, turned, moved2, moved10 = cuts[0::2]
    assert base.shape == (rows["n"], 4)
    turn = torch.rad2deg(turned[:, 3] - base[:, 3])
    torch.testing.assert_close(turn.abs(), torch.full_like(turn, 10.0), atol=1e-3, rtol=0)
    assert (turn > 0).any() and (turn < 0).any() and torch.equal(turned[:, :3], base[:, :3])  # both ways, in place
    for q, mm in ((moved2, 2.0), (moved10, 10.0)):
        shift = torch.linalg.vector_norm(q[:, :2] - base[:, :2], dim=1) * 1000
        torch.testing.assert_close(shift, torch.full_like(shift, mm), atol=1e-3, rtol=0)
        assert torch.equal(q[:, 2:], base[:, 2:])  # moved, not turned
    for name, out in zip(names, outputs[1:]):
        for net in ("merge xi", "place xi_p"):
            change, p = rows[name][net]
            assert change == pytest.approx(float((out[net] - outputs[0][net]).mean()), abs=1e-6)
            assert p == pytest.approx(float((outputs[0][net] > out[net]).float().mean()), abs=1e-9)
            assert change != 0.0  # the windows were cut again, elsewhere
    assert 0.0 < rows["moved 10 mm"]["place xi_p"][1] < 1.0  # the logits moved both ways
    # the same pose, unperturbed, must read no change: a zero move is the executed pose itself
    zero = sens.sensitivity(model, f"{tmp_path / 'buf'}", turns=(), moves=(0,), limit=40, object_set="none")
    assert zero["moved 0 mm"]["place xi_p"] == (0.0, 0.0)


def test_pose_sensitivity_half_turns_score_only_objects_without_symmetry(tmp_path, model):
    """``half_turn``: the two 180 deg rows read only the objects without symmetry, and turning the
    grasp window leaves the Place NN (which never sees the grasp) exactly where it was."""
    from torchrl_pp.envs import make_object_set

    sens = load_script("pose_sensitivity")
    names = [o.name for o in make_object_set("primitives")]
    td = make_synthetic_transitions(64, seed=4)
    ids = torch.where(torch.arange(64) % 2 == 0, names.index("l_block"), names.index("cube"))
    td.set(("next", K.OBJECT_ID), ids)
    TransitionStore(tmp_path / "buf", capacity=64).extend(td)
    rows = sens.sensitivity(model, str(tmp_path / "buf"), turns=(10,), moves=(), limit=64, object_set="primitives",
                            half_turn=True)
    ok = td[td["next", K.GRASP_SUCCESS].flatten()]
    assert rows["n"] == len(ok)  # a 10 deg turn keeps the cube (period 90) and the L-block
    assert rows["n half turn"] == int((ok["next", K.OBJECT_ID] == names.index("l_block")).sum()) > 0
    assert rows["grasp turned 180"]["place xi_p"] == (0.0, 0.0)
    change, p = rows["grasp turned 180"]["merge xi"]
    assert math.isfinite(change) and change != 0.0 and 0.0 <= p <= 1.0
    assert math.isfinite(rows["place turned 180"]["place xi_p"][0])
    assert "n half turn" not in sens.sensitivity(model, str(tmp_path / "buf"), turns=(10,), moves=(), limit=64,
                                                 object_set="primitives")
