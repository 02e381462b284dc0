"""The malloc settings apply on Linux/glibc and can be switched off."""

from __future__ import annotations

import platform
import sys

import pytest

from ucfnet.runtime.allocator import keep_freed_memory


def test_opt_out_leaves_malloc_alone(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("UCFNET_KEEP_FREED_MEMORY", "0")
    assert keep_freed_memory() is False


@pytest.mark.skipif(not sys.platform.startswith("linux") or platform.libc_ver()[0] != "glibc",
                    reason="mallopt is glibc's")
def test_settings_apply_on_glibc(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("UCFNET_KEEP_FREED_MEMORY", raising=False)
    assert keep_freed_memory() is True
