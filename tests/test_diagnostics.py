"""The diagnostic scripts under scripts/ that read a run's buffer (no simulator)."""
from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import torch

from torchrl_pp import keys as K
from torchrl_pp.buffer import TransitionStore
from torchrl_pp.model_io import save_model
from torchrl_pp.nets import NetConfig, PickPlaceNets
from torchrl_pp.samples import make_synthetic_transitions

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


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


def test_type_probe_reads_a_type_the_windows_show(tmp_path):
    probe = load_script("embedding_type_probe")
    store_with_types(tmp_path / "train", 240, seed=0)
    store_with_types(tmp_path / "test", 120, seed=1)
    model = save_model(tmp_path / "model.pt", PickPlaceNets(NetConfig(width=0.25)), recipe={})
    rows = probe.probe(model, [str(tmp_path / "train")], [str(tmp_path / "test"), f"{tmp_path / 'test'}:0:40"],
                       supervised=True, epochs=15, seed=0)
    assert rows["n"][0] > 80 and rows["n"][1] < rows["n"][0]  # the range reads only its part
    chance = rows["chance (most frequent type)"][0]
    assert 0.3 < chance < 0.7
    # the boxes' heights are the window's pixel values: a CNN trained on the label must read them
    assert rows["supervised CNN on grasp window"][0] > max(0.85, chance + 0.2)
    assert rows["supervised CNN on place pair (before, result)"][0] > max(0.85, chance + 0.2)
    for name in ("z_g", "z_p", "z_g - z_p"):
        assert 0.0 <= rows[f"linear probe on {name}"][0] <= 1.0


def test_pose_sensitivity_recuts_the_pair_and_reads_no_change_at_zero(tmp_path):
    """Each perturbation re-cuts the pair (the logits move, both ways for an untrained net), and a
    zero perturbation is the executed pose itself (no change, never strictly higher)."""
    sens = load_script("pose_sensitivity")
    TransitionStore(tmp_path / "buf", capacity=64).extend(make_synthetic_transitions(64, seed=3))
    nets = PickPlaceNets(NetConfig(width=0.25))
    model = save_model(tmp_path / "model.pt", nets, recipe={})
    rows = sens.sensitivity(model, f"{tmp_path / 'buf'}:0:64", turns=(10,), moves=(2, 10), limit=40, object_set="none")
    assert 0 < rows["n"] <= 40
    assert set(rows) == {"n", "turned 10 deg", "moved 2 mm", "moved 10 mm"}
    for name in ("turned 10 deg", "moved 2 mm", "moved 10 mm"):
        for net in ("merge xi", "place xi_p"):
            change, p = rows[name][net]
            assert math.isfinite(change) and 0.0 <= p <= 1.0
    assert 0.0 < rows["moved 10 mm"]["place xi_p"][1] < 1.0  # the windows were cut again, elsewhere
    # the same pose, unperturbed, must read no change: a zero move is the executed pose itself
    zero = sens.sensitivity(model, f"{tmp_path / 'buf'}", turns=(), moves=(0,), limit=40, object_set="none")
    assert zero["moved 0 mm"]["place xi_p"] == (0.0, 0.0)


def test_pose_sensitivity_half_turns_score_only_objects_without_symmetry(tmp_path):
    """``half_turn``: the two 180 deg rows read only the objects without symmetry, and turning the
    grasp window leaves the Place NN (which never sees the grasp) exactly where it was."""
    from torchrl_pp.envs import make_object_set

    sens = load_script("pose_sensitivity")
    names = [o.name for o in make_object_set("primitives")]
    td = make_synthetic_transitions(64, seed=4)
    ids = torch.where(torch.arange(64) % 2 == 0, names.index("l_block"), names.index("cube"))
    td.set(("next", K.OBJECT_ID), ids)
    TransitionStore(tmp_path / "buf", capacity=64).extend(td)
    model = save_model(tmp_path / "model.pt", PickPlaceNets(NetConfig(width=0.25)), recipe={})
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
