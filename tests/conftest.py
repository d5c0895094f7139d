"""Shared test helpers."""

from __future__ import annotations


def register_method(monkeypatch, method) -> None:
    """Add a runner method for one test: to the registry and to the names a spec may list."""
    import cfb_sb3.experiments.methods as methods_module
    import cfb_sb3.experiments.spec as spec_module

    monkeypatch.setitem(methods_module.METHODS, method.name, method)
    monkeypatch.setattr(spec_module, "METHOD_NAMES", (*spec_module.METHOD_NAMES, method.name))
