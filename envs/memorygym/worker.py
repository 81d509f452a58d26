"""The child process of :class:`envs.memorygym.remote.RemoteMemoryGymEnv`: ``python -m envs.memorygym.worker``.

It builds one :class:`envs.memorygym.common.LocalMemoryGymEnv` and answers pickled ``init``/``reset``/``step``
requests from stdin on stdout until ``close`` or end of file (its parent went away).
"""

from __future__ import annotations

import os
import pickle
import sys
from typing import Any


def serve() -> None:
    """The child's loop: build one LocalMemoryGymEnv, answer reset/step until close or end of file."""
    # Requests come on stdin, answers go on the real stdout; anything the libraries print goes to stderr instead.
    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    requests = sys.stdin.buffer
    env = None
    try:
        while True:
            try:
                command, args = pickle.load(requests)
            except EOFError:
                return
            if command == "close":
                return
            try:
                if command == "init":
                    from envs.memorygym.common import LocalMemoryGymEnv

                    task, settings = args
                    env = LocalMemoryGymEnv(task, **settings)
                    value: Any = None
                elif command == "reset":
                    value = env.reset(seed=args[0])
                elif command == "step":
                    value = env.step(args[0])
                else:
                    raise ValueError(f"unknown request {command!r}")
                answer = (True, value)
            except Exception as err:  # noqa: BLE001 - passed back to the parent, which raises it
                answer = (False, f"{type(err).__name__}: {err}")
            pickle.dump(answer, out, protocol=pickle.HIGHEST_PROTOCOL)
            out.flush()
    finally:
        if env is not None:
            env.close()


if __name__ == "__main__":
    serve()
