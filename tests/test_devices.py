"""The shared device rule."""

import pytest

from ugt import UgtError
from ugt.devices import resolve_device


def test_device_rule_on_a_cpu_machine(monkeypatch):
    import torch

    monkeypatch.setattr(torch.cuda, "device_count", lambda: 0)
    assert resolve_device("auto") == "cpu" and resolve_device("cpu") == "cpu"
    with pytest.raises(UgtError, match="no CUDA device"):
        resolve_device("cuda:0")
    with pytest.raises(UgtError, match="unknown device"):
        resolve_device("tpu")


def test_device_rule_under_torchrun(monkeypatch):
    import torch

    monkeypatch.setattr(torch.cuda, "device_count", lambda: 4)
    monkeypatch.setenv("LOCAL_RANK", "2")
    assert resolve_device("auto") == "cuda:2" and resolve_device("cuda") == "cuda:2"
    assert resolve_device("cuda:1") == "cuda:1"


def test_matmul_precision_holds_inside_the_block_only():
    import torch

    from ugt.devices import matmul_precision
    from ugt.encoders.chamfer import nearest_index

    torch.set_float32_matmul_precision("high")
    try:
        with pytest.raises(RuntimeError), matmul_precision("highest"):
            assert torch.get_float32_matmul_precision() == "highest"
            raise RuntimeError("a stage failed")
        assert torch.get_float32_matmul_precision() == "high"  # restored on the way out, failure or not
        a, b = torch.rand(2, 5, 3), torch.rand(2, 7, 3)
        ref = torch.cdist(a.double(), b.double()).argmin(-1)
        assert torch.equal(nearest_index(a, b), ref)  # Chamfer's neighbours in IEEE fp32 whatever the caller set
        assert torch.get_float32_matmul_precision() == "high"
    finally:
        torch.set_float32_matmul_precision("highest")
