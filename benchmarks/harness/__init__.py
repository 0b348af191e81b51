"""The harness: what a run is (``spec``), how it runs and resumes (``runner``, ``store``), where its jobs run
(``executors``, ``worker``, ``evaluation``), what they show while they run (``progress``), the named runs
(``presets``), and the scoring of a policy trained elsewhere (``scoring``: :func:`score_policy`)."""

from __future__ import annotations

from typing import Any


def __getattr__(name: str) -> Any:
    # lazy (PEP 562): ``benchmarks.harness.score_policy`` without importing the runner and the executors
    # with every ``benchmarks.harness.spec`` import.
    if name in ("score_policy", "standard_env_kwargs", "PolicyAgent"):
        from benchmarks.harness import scoring

        return getattr(scoring, name)
    raise AttributeError(f"module 'benchmarks.harness' has no attribute {name!r}")
