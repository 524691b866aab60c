"""Training with several collector processes (surviving a killed worker) and with TorchRL's Ray backend."""
import os
import signal
import subprocess
import sys
import time

import pytest

pytest.importorskip("sapien")

from torchrl_pp.data.buffer import TransitionStore  # noqa: E402
from torchrl_pp.nets.model_io import load_model  # noqa: E402

SMALL = ["collect.actions_per_batch=4", "train.min_transitions=8", "train.updates_per_batch=1",
         "train.batch_size=8", "policy.rotations=3", "policy.proposals=4", "policy.width=0.25",
         "logger.backend=csv", "logger.picture_every=1000000"]


def _cmd(run, *extra):
    return [sys.executable, "-m", "torchrl_pp", "train", "quickstart", *SMALL, *extra, "--run-dir", str(run), "--no-eval"]


def _children(pid):
    out = subprocess.run(["pgrep", "-P", str(pid), "-f", "spawn_main"], capture_output=True, text=True).stdout
    return [int(p) for p in out.split()]


def test_multiprocess_collection_survives_a_killed_worker(tmp_path):
    run = tmp_path / "multi"
    total = 120
    proc = subprocess.Popen(_cmd(run, f"collect.total_actions={total}", "exploration.bootstrap_actions=100",
                                 "collect.backend=multi_async", "collect.workers=2"),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.time() + 200
    while time.time() < deadline:  # kill one worker once the run is collecting
        store_meta = run / "buffer" / "buffer_metadata.json"
        if store_meta.exists() and len(_children(proc.pid)) == 2:
            break
        time.sleep(0.3)
    workers = _children(proc.pid)
    assert len(workers) == 2, "collector workers did not start"
    os.kill(workers[0], signal.SIGKILL)
    out, _ = proc.communicate(timeout=900)
    assert proc.returncode == 0, out[-3000:]
    assert "collector failed" in out and "restart 1" in out
    store = TransitionStore(run / "buffer", capacity=100000)
    assert len(store) == total  # the run finished its actions despite the crash
    assert store[:total]["next", "grasp_success"].any()
    info = load_model(run).info
    assert info["actions"] == total and info["updates"] > 0


def test_ray_backend_on_a_local_instance(tmp_path):
    pytest.importorskip("ray")
    run = tmp_path / "ray"
    r = subprocess.run(_cmd(run, "collect.total_actions=16", "exploration.bootstrap_actions=8", "collect.backend=ray",
                            "collect.workers=1"), capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert len(TransitionStore(run / "buffer", capacity=100000)) == 16
    assert load_model(run).info["updates"] > 0
