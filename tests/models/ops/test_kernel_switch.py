"""The kernel switch: the fast build and the reference build (stock PyTorch ops) give the same
outputs and gradients, and the fast kernels run only on CPU float32 outside autocast."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch
from torch import nn

from ucfnet.losses.stereo import stereo_loss
from ucfnet.models.ops import conv3d as conv3d_module
from ucfnet.models.ops import norm_act
from ucfnet.models.ops.switch import KERNELS_ENV, fast_kernels_for, kernels, set_kernels, use_kernels
from ucfnet.models.stereo.layers import conv_bn_act_3d
from ucfnet.models.stereo.network import UCFNet

WEIGHTS = {"stage3": 0.5, "stage2": 0.7, "stage1": 1.0, "refined": 1.0}


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


def _calibrated(model: UCFNet, left: torch.Tensor, right: torch.Tensor) -> UCFNet:
    """Running statistics of one pass (an uncalibrated eval network amplifies rounding without bound)."""
    for norm in model.modules():
        if isinstance(norm, nn.modules.batchnorm._BatchNorm):
            norm.momentum = None
    with torch.no_grad(), use_kernels("reference"):
        model.train()(left, right)
    return model


def _step(model: UCFNet, left: torch.Tensor, right: torch.Tensor, target: torch.Tensor, mode: str
          ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    model.zero_grad()
    with use_kernels(mode):
        loss = stereo_loss(model.train()(left, right)["stages"], target, WEIGHTS, max_disp=64)
        loss.backward()
    return loss.detach(), {name: p.grad.clone() for name, p in model.named_parameters() if p.grad is not None}


def _relative_errors(grads: dict[str, torch.Tensor], exact: dict[str, torch.Tensor]) -> dict[str, float]:
    """max |Δ| / max |exact| per parameter; a gradient that is exactly zero in float64 (the
    1/4-scale cascade scalars here: 1e-17) is measured against 1e-4 instead."""
    return {name: ((grad.double() - exact[name]).abs().max() / exact[name].abs().max().clamp_min(1e-4)).item()
            for name, grad in grads.items()}


def test_fast_and_reference_builds_agree_on_outputs_and_gradients() -> None:
    """Outputs: fast and reference within 1e-3 (pixels; 6e-4 measured). Gradients: both held to the reference build in
    float64 (the exact gradient at float32's precision). The fast build comes within 2e-3 of it
    on every parameter (6e-4 measured); the stock ops in float32 within 5e-2 (3e-2 measured, on
    the 1/2-scale cascade's alpha and beta: their gradient sums many cancelling terms)."""
    torch.manual_seed(0)
    left, right = torch.rand(1, 3, 64, 96), torch.rand(1, 3, 64, 96)
    model = _calibrated(UCFNet(max_disp=64, width=0.125), left, right)
    state = {k: v.clone() for k, v in model.state_dict().items()}
    model.eval()
    with torch.no_grad():
        with use_kernels("fast"):
            fast = model(left, right)
        with use_kernels("reference"):
            reference = model(left, right)
    for key in ("disparity", "disparity_unrefined", "uncertainty"):
        torch.testing.assert_close(fast[key], reference[key], rtol=1e-3, atol=1e-3)

    target = torch.rand(1, 64, 96) * 40.0
    fast_loss, fast_grads = _step(model, left, right, target, "fast")
    model.load_state_dict(state)
    reference_loss, reference_grads = _step(model, left, right, target, "reference")
    model.load_state_dict(state)
    exact_loss, exact_grads = _step(model.double(), left.double(), right.double(), target.double(), "reference")
    torch.testing.assert_close(fast_loss.double(), exact_loss, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(reference_loss.double(), exact_loss, rtol=1e-4, atol=1e-5)
    assert fast_grads.keys() == reference_grads.keys() == exact_grads.keys() and len(fast_grads) > 100
    fast_errors, reference_errors = _relative_errors(fast_grads, exact_grads), _relative_errors(reference_grads,
                                                                                               exact_grads)
    worst_fast, worst_reference = max(fast_errors, key=fast_errors.get), max(reference_errors, key=reference_errors.get)
    assert fast_errors[worst_fast] < 2e-3, (worst_fast, fast_errors[worst_fast])
    assert reference_errors[worst_reference] < 5e-2, (worst_reference, reference_errors[worst_reference])


def test_the_reference_build_calls_no_fast_kernel(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*args, **kwargs):
        raise AssertionError("a fast kernel ran under the reference kernels")

    monkeypatch.setattr(conv3d_module.torch, "mkldnn_convolution", refuse)
    monkeypatch.setattr(norm_act.torch, "native_batch_norm", refuse)
    torch.manual_seed(0)
    model = UCFNet(max_disp=64, width=0.125)
    left, right = torch.rand(1, 3, 64, 96), torch.rand(1, 3, 64, 96)
    with use_kernels("reference"):
        loss = stereo_loss(model.train()(left, right)["stages"], torch.rand(1, 64, 96) * 40, WEIGHTS, max_disp=64)
        loss.backward()
        with torch.no_grad():
            model.eval()(left, right)
    with pytest.raises(AssertionError, match="fast kernel"), torch.no_grad():
        model.eval()(left, right)  # the fast build does call them: the check above could fail


def test_fast_kernels_only_for_cpu_float32_outside_autocast() -> None:
    x = torch.rand(2, 2)
    assert kernels() == "fast" and fast_kernels_for(x)
    assert not fast_kernels_for(x.double()) and not fast_kernels_for(x.half()) and not fast_kernels_for(x.bfloat16())
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert not fast_kernels_for(x)
    with use_kernels("reference"):
        assert not fast_kernels_for(x)
    assert kernels() == "fast"
    with pytest.raises(ValueError, match="kernels must be one of fast, reference"):
        set_kernels("turbo")


def test_half_precision_training_takes_stock_batch_norm_and_stays_finite() -> None:
    """The fused norm's sums overflow fp16 (issue 16): in half precision the stock op runs."""
    torch.manual_seed(0)
    block = conv_bn_act_3d(8, 8).half().train()
    x = (torch.rand(1, 8, 16, 64, 128) + 1.0).half().requires_grad_()
    out = block(x)
    assert out.dtype == torch.float16 and torch.isfinite(out).all()
    assert torch.isfinite(block[0].norm.running_mean).all()


def test_a_bad_environment_value_is_one_clear_error() -> None:
    run = subprocess.run([sys.executable, "-c", "import ucfnet.models.ops.switch"], capture_output=True, text=True,
                         env={KERNELS_ENV: "turbo", "PATH": ""})
    assert run.returncode != 0 and f"{KERNELS_ENV}: kernels must be one of fast, reference" in run.stderr
