"""Opt-in plugin that counts the ``assert`` statements executed (and passed) per test, to show that a change to
the suite kept what it asserts (docs/test-suite.md). Not loaded by default; run as

    ASSERT_COUNT_OUT=/tmp/counts python3 -m pytest -q -p assertcount -o enable_assertion_pass_hook=true

(with ``PYTHONDONTWRITEBYTECODE=1`` and no stale ``tests/__pycache__``: pytest rewrites the asserts for the pass
hook only when it compiles a test module, not when it reuses a cached one). pytest calls
``pytest_assertion_pass`` for every passing assert in a module it rewrites: the test modules and conftest.py, so an
assert inside a shared fixture (tests/conftest.py's flights) counts for the test whose setup ran it. Each process
(also each pytest-xdist worker) appends ``nodeid<TAB>count`` lines to ``$ASSERT_COUNT_OUT/<pid>.tsv``."""

from __future__ import annotations

import os
from collections import Counter
from pathlib import Path

_counts: Counter = Counter()


def pytest_assertion_pass(item, lineno, orig, expl):
    _counts[item.nodeid] += 1


def pytest_sessionfinish(session):
    out = os.environ.get("ASSERT_COUNT_OUT")
    if not out:
        return
    Path(out).mkdir(parents=True, exist_ok=True)
    with open(Path(out) / f"{os.getpid()}.tsv", "a") as fh:
        for nodeid, n in sorted(_counts.items()):
            fh.write(f"{nodeid}\t{n}\n")


def static_counts(root: Path) -> dict[str, int]:
    """``assert`` statements written in each Python file under ``root`` (the source, not what runs)."""
    import ast

    out = {}
    for path in sorted(root.rglob("*.py")):
        tree = ast.parse(path.read_text(), str(path))
        out[str(path.relative_to(root.parent))] = sum(isinstance(n, ast.Assert) for n in ast.walk(tree))
    return out


if __name__ == "__main__":  # python3 tests/assertcount.py: the assert statements per file under tests/, and the total
    counts = static_counts(Path(__file__).resolve().parent)
    for name, n in counts.items():
        print(f"{n}\t{name}")
    print(f"{sum(counts.values())}\ttotal")
