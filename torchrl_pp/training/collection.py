"""Collection that survives its workers: a crashed process or a simulator error is logged, the
collector is rebuilt, and collection goes on.

TorchRL's multi-process collectors notice a dead worker only when they next read its queue,
and a weight sync waits for the dead worker's acknowledgement (``TORCHRL_WEIGHT_SYNC_TIMEOUT``,
120 s by default). :class:`RestartingCollector` checks the workers before each weight sync and
rebuilds the whole collector from its factory after any failure inside collection, so the
learner never blocks on a dead process. Transitions already stored are kept; the new
collector continues from the run's current action count.
"""
from __future__ import annotations

from typing import Callable


def _is_alive(proc) -> bool:
    """``proc.is_alive()``, reading a process object TorchRL has already closed as dead."""
    try:
        return proc.is_alive()
    except ValueError:  # "process object is closed": the collector reaped it after a failure
        return False


class RestartingCollector:
    """Iterate TorchRL collector batches, rebuilding the collector after a failure.

    Args:
        factory: builds a fresh collector (it should start from the run's current count).
        max_restarts: failures tolerated in total before the run gives up.
        on_restart: called with the exception and the restart count (logging).

    Examples:
        >>> class Flaky:  # a stand-in collector whose first instance fails after one batch
        ...     made = 0
        ...     def __init__(self):
        ...         Flaky.made += 1
        ...         self.first = Flaky.made == 1
        ...     def __iter__(self):
        ...         yield "batch"
        ...         if self.first:
        ...             raise RuntimeError("worker died")
        ...     def shutdown(self):
        ...         pass
        >>> rc = RestartingCollector(Flaky, max_restarts=2)
        >>> list(rc), rc.restarts
        (['batch', 'batch'], 1)
    """

    def __init__(self, factory: Callable[[], object], *, max_restarts: int = 5,
                 on_restart: Callable[[BaseException, int], None] | None = None):
        self.factory = factory
        self.max_restarts = int(max_restarts)
        self.on_restart = on_restart
        self.restarts = 0
        self.collector = None
        self._it = None

    def __iter__(self):
        while True:
            if self.collector is None:
                self.collector = self.factory()
                self._it = iter(self.collector)
            try:
                batch = next(self._it)
            except StopIteration:
                return
            except Exception as err:  # a crashed worker, a broken pipe, a simulator failure
                self._restart(err)
                continue
            yield batch

    def workers_alive(self) -> bool:
        procs = getattr(self.collector, "procs", None) or []
        return all(_is_alive(p) for p in procs)

    def update_policy_weights_(self) -> None:
        """Push the policy's weights (and its exploration buffers) to the workers."""
        if self.collector is None:
            return
        if not self.workers_alive():
            self._restart(RuntimeError("a collector worker process died"))
            return
        try:
            self.collector.update_policy_weights_()
        except Exception as err:
            self._restart(err)

    def _restart(self, err: BaseException) -> None:
        self.restarts += 1
        if self.restarts > self.max_restarts:
            raise RuntimeError(f"collection failed {self.restarts} times; last error: {err!r}") from err
        if self.on_restart is not None:
            self.on_restart(err, self.restarts)
        self._close()

    def _close(self) -> None:
        c, self.collector, self._it = self.collector, None, None
        if c is None:
            return
        for proc in getattr(c, "procs", None) or []:  # a dead peer can make a clean shutdown wait
            if _is_alive(proc):
                try:
                    proc.terminate()
                except ValueError:  # closed between the check and the call
                    pass
        try:
            c.shutdown()
        except Exception:
            pass

    def shutdown(self) -> None:
        c, self.collector = self.collector, None
        if c is not None:
            c.shutdown()
