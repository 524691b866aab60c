"""Training with several collector processes and with TorchRL's Ray backend on a local Ray instance."""
import subprocess
import sys

import pytest

pytest.importorskip("sapien")

from torchrl_pp.buffer import TransitionStore  # noqa: E402
from torchrl_pp.model_io import load_model  # noqa: E402

SMALL = ["collect.actions_per_batch=4", "exploration.bootstrap_actions=8", "train.min_transitions=8",
         "train.updates_per_batch=1", "train.batch_size=8", "policy.rotations=3", "policy.proposals=4",
         "policy.width=0.25", "logger.backend=csv", "logger.picture_every=1000000"]


def _train(run, *extra):
    r = subprocess.run([sys.executable, "-m", "torchrl_pp", "train", "quickstart", *SMALL, *extra,
                        "--run-dir", str(run), "--no-eval"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return r


@pytest.mark.parametrize("backend,workers", [("multi_async", 2), ("ray", 1)])
def test_backend_collects_and_trains(tmp_path, backend, workers):
    if backend == "ray":
        pytest.importorskip("ray")
    run = tmp_path / backend
    _train(run, "collect.total_actions=16", f"collect.backend={backend}", f"collect.workers={workers}")
    store = TransitionStore(run / "buffer", capacity=100000)
    assert len(store) == 16
    assert store[:16]["next", "grasp_success"].any()  # the bootstrap's oracle grasps do succeed
    info = load_model(run).info
    assert info["actions"] == 16 and info["updates"] > 0
