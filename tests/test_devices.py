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
