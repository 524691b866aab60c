"""RestartingCollector with worker processes the collector has already reaped (no simulator)."""
import multiprocessing as mp

from torchrl_pp.training.collection import RestartingCollector


def _exit_now():
    pass


class _ReapedCollector:
    """A stand-in for a TorchRL multi-process collector that closed its dead worker itself."""

    made = 0

    def __init__(self):
        _ReapedCollector.made += 1
        self.first = _ReapedCollector.made == 1
        proc = mp.get_context("spawn").Process(target=_exit_now)
        proc.start()
        proc.join()
        if self.first:
            proc.close()  # what TorchRL does on a failure: later is_alive() raises ValueError
        self.procs = [proc]

    def __iter__(self):
        yield "batch"
        if self.first:
            raise RuntimeError("At least one process failed: worker 0 (exit code -9)")

    def update_policy_weights_(self):
        pass

    def shutdown(self):
        pass


def test_restart_after_the_collector_closed_its_dead_worker():
    _ReapedCollector.made = 0
    rc = RestartingCollector(_ReapedCollector, max_restarts=2)
    assert list(rc) == ["batch", "batch"]
    assert rc.restarts == 1


def test_a_closed_worker_counts_as_dead_before_a_weight_sync():
    _ReapedCollector.made = 0
    rc = RestartingCollector(_ReapedCollector, max_restarts=2)
    it = iter(rc)
    next(it)
    rc.update_policy_weights_()  # the reaped worker must trigger a rebuild, not a ValueError
    assert rc.restarts == 1 and rc.collector is None
