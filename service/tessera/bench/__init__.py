"""Tessera's benchmarks: ``tessera bench`` (run time against error, POV-Ray beside it; its
``--quality`` and ``--scale`` runs), ``tessera bench-devices``, ``bench-http`` and
``bench-cluster``.

The names below are imported on first use, not with the package: the benchmarks' child
programs run as ``python -m tessera.bench.<module>``, which imports this package first, and
the compile child's clock (its "startup": importing the engine) must not start with the
bench already loaded.
"""

from importlib import import_module

_EXPORTS = {
    "SCENES": "config",
    "BenchConfig": "config",
    "error_metrics": "metrics",
    "flip_error": "metrics",
    "markdown_report": "report",
    "run_bench": "run",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(import_module(f".{_EXPORTS[name]}", __name__), name)
