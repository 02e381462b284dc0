"""seed_everything asks torch for deterministic kernels without loading torch._inductor."""

from __future__ import annotations

import subprocess
import sys

SEED_AND_REPORT = """
import sys, torch
from ucfnet.runtime.seeding import seed_everything
assert not torch.are_deterministic_algorithms_enabled()
seed_everything(0)
print(torch.are_deterministic_algorithms_enabled(), torch.is_deterministic_algorithms_warn_only_enabled(),
      "torch._inductor" in sys.modules)
"""

REFERENCE = """
import sys, torch
import torch._inductor.config as inductor_config
from ucfnet.runtime.seeding import seed_everything
seed_everything(0)
print(torch.are_deterministic_algorithms_enabled(), torch.is_deterministic_algorithms_warn_only_enabled(),
      inductor_config.deterministic)
"""


def _run(code: str) -> str:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()


def test_the_flags_are_set_and_inductor_is_not_imported() -> None:
    assert _run(SEED_AND_REPORT) == "True True False"


def test_with_inductor_loaded_its_flag_is_set_too() -> None:
    assert _run(REFERENCE) == "True True True"
