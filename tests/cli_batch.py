"""Run several ``torchrl-pp`` command lines in one Python process, as separate runs would see them.

Every command line of the one-line-error tests costs the imports of torch and TorchRL (about
3 s here) when it is its own process; this driver pays them once. For each command line it
points file descriptors 1 and 2 at files of their own, so whatever reaches the terminal
(``print``, logging, tqdm, C extensions) is captured per command, calls
``torchrl_pp.cli.commands.main`` and records the exit status; an uncaught exception is printed as a
traceback into that command's stderr, as the interpreter would. The real entry point,
``python -m torchrl_pp`` in a process of its own, is tested beside it (one error, ``--help``, the
training runs).

Usage: ``python tests/cli_batch.py`` with a JSON list of argument lists on stdin; prints a JSON
list of ``{"returncode", "stdout", "stderr"}`` on the original stdout.
"""
import json
import os
import sys
import tempfile
import traceback


def run_one(argv: list) -> dict:
    from torchrl_pp.cli.commands import main

    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        sys.stdout.flush(), sys.stderr.flush()
        saved = os.dup(1), os.dup(2)
        os.dup2(out.fileno(), 1), os.dup2(err.fileno(), 2)
        try:
            code = main(argv)
        except SystemExit as stop:  # argparse's errors and --help
            code = stop.code if isinstance(stop.code, int) else (0 if stop.code is None else 1)
        except BaseException:  # noqa: BLE001 -- reported as the interpreter would, then judged by the test
            traceback.print_exc()
            code = 1
        finally:
            sys.stdout.flush(), sys.stderr.flush()
            os.dup2(saved[0], 1), os.dup2(saved[1], 2)
            os.close(saved[0]), os.close(saved[1])
        out.seek(0), err.seek(0)
        return {"returncode": int(code or 0), "stdout": out.read(), "stderr": err.read()}


if __name__ == "__main__":
    results = [run_one(argv) for argv in json.load(sys.stdin)]
    sys.stdout.write(json.dumps(results))
