"""Shared test helpers."""

from __future__ import annotations


def register_method(monkeypatch, method) -> None:
    """Add a runner method for one test: to the registry and to the names a spec may list."""
    import cfb_sb3.experiments.methods as methods_module
    import cfb_sb3.experiments.spec as spec_module

    monkeypatch.setitem(methods_module.METHODS, method.name, method)
    monkeypatch.setattr(spec_module, "METHOD_NAMES", (*spec_module.METHOD_NAMES, method.name))


def load_bench(name: str):
    """Import ``bench/<name>.py`` (a script folder, not a package) as a module."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "bench" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
