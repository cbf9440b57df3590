"""credtorch.study.allocator: glibc's freed-memory settings."""

from __future__ import annotations

import pytest


def test_keeping_freed_memory_is_applied_once_and_can_be_turned_off(monkeypatch):
    """``credtorch.study.allocator.keep_freed_memory``: glibc's ``mallopt`` accepts the settings (this suite runs
    on glibc Linux; the conftest applied them already), the answer is cached, and
    ``CREDTORCH_MALLOC=default`` leaves the allocator alone."""
    import platform

    from credtorch.study import allocator

    if platform.libc_ver()[0] != "glibc":
        pytest.skip("glibc's mallopt")
    assert allocator.keep_freed_memory() is True
    monkeypatch.setattr(allocator, "_done", None)
    monkeypatch.setenv("CREDTORCH_MALLOC", "default")
    assert allocator.keep_freed_memory() is False and allocator._done is False
    monkeypatch.delenv("CREDTORCH_MALLOC")
    assert allocator.keep_freed_memory() is False  # cached: one decision per process
    monkeypatch.setattr(allocator, "_done", None)
    assert allocator.keep_freed_memory() is True
