"""Kill points for the resume tests (``tests/test_stage.py``).

Python imports this module at start-up in every process whose ``PYTHONPATH`` starts with this
folder and whose environment has ``NAVIDA_TEST_KILL``: the build's main process, the local pool's
workers (forked) and Ray's worker processes (started by the raylet, which inherits the driver's
environment). Elsewhere it does nothing.

``NAVIDA_TEST_KILL = "MODULE|PATTERN|K|WHEN|DIR"``: when ``MODULE`` (the module whose ``_commit`` does
every atomic rename) is imported, its ``_commit`` is wrapped. Each commit of a path matching the
regex ``PATTERN`` claims the next number from the counter file ``DIR/count`` (under an exclusive
lock, so the count is over every process of the run). The K-th is the kill point:

- ``before``: SIGKILL the build's main process and this process before the rename;
- ``after``: the same right after the rename;
- ``main``: SIGKILL only the main process, right after the rename (a worker that outlives it must
  be stopped by the engine, which the test checks).

With ``before``/``after`` a later matching commit (another worker racing with the killed one) is
killed before its rename too, so a run makes at most K matching commits however its workers are
scheduled: what a run leaves for the next one is bounded, and each kill point is reached.
Every claim is logged to ``DIR/log`` (``n pid path``, then ``kill`` when the process kills).
The main process is the first process that imports this module (its pid goes to the environment
as ``NAVIDA_TEST_KILL_MAIN`` for every process it starts).
"""

from __future__ import annotations

import os

_SPEC = os.environ.get("NAVIDA_TEST_KILL")


def _install(spec: str) -> None:
    import fcntl
    import importlib.abc
    import importlib.machinery
    import re
    import signal
    import sys

    module, rest = spec.split("|", 1)
    pattern, k_s, when, folder = rest.rsplit("|", 3)
    k = int(k_s)
    os.environ.setdefault("NAVIDA_TEST_KILL_MAIN", str(os.getpid()))
    main = int(os.environ["NAVIDA_TEST_KILL_MAIN"])
    rx = re.compile(pattern)

    def log(text: str) -> None:
        with open(os.path.join(folder, "log"), "a") as f:
            f.write(text + "\n")

    def claim(path: str) -> int:
        fd = os.open(os.path.join(folder, "count"), os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            n = int(os.pread(fd, 32, 0).strip() or b"0") + 1
            os.pwrite(fd, str(n).encode().ljust(32), 0)
            log(f"{n} {os.getpid()} {path}")
            return n
        finally:
            os.close(fd)

    def kill(self_too: bool) -> None:
        log(f"kill {os.getpid()}")
        os.kill(main, signal.SIGKILL)
        if self_too:
            os.kill(os.getpid(), signal.SIGKILL)

    def wrap(mod: object) -> None:
        orig = mod._commit  # type: ignore[attr-defined]

        def commit(tmp: object, path: object) -> None:
            n = claim(str(path)) if rx.search(str(path)) else 0
            if n and when != "main" and (n > k or (n == k and when == "before")):
                kill(True)
            orig(tmp, path)
            if n == k and when in ("after", "main"):
                kill(when == "after")

        mod._commit = commit  # type: ignore[attr-defined]

    class Loader(importlib.abc.Loader):
        def __init__(self, inner: importlib.abc.Loader) -> None:
            self.inner = inner

        def create_module(self, spec: importlib.machinery.ModuleSpec) -> object:
            return self.inner.create_module(spec)

        def exec_module(self, mod: object) -> None:
            self.inner.exec_module(mod)  # type: ignore[arg-type]
            wrap(mod)

    class Finder(importlib.abc.MetaPathFinder):
        def find_spec(self, name: str, path: object, target: object = None) -> importlib.machinery.ModuleSpec | None:
            if name != module:
                return None
            for finder in sys.meta_path:
                if finder is self:
                    continue
                spec = finder.find_spec(name, path, target)  # type: ignore[attr-defined]
                if spec is not None and spec.loader is not None:
                    spec.loader = Loader(spec.loader)
                    return spec
            return None

    if module in sys.modules:
        wrap(sys.modules[module])
    else:
        sys.meta_path.insert(0, Finder())


if _SPEC:
    _install(_SPEC)
