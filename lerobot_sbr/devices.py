"""The torch device a run uses: ``auto`` (the default) picks an accelerator when there is one."""

from __future__ import annotations

import torch

from lerobot_sbr.errors import SBRError

AUTO = "auto"


def auto_device() -> str:
    """CUDA, else MPS, else the CPU.

    Not LeRobot's ``auto_select_torch_device``: it warns "this will be slow" on every CPU run, and the CPU
    is a normal choice for retrieval on small datasets.
    """
    if torch.cuda.is_available():
        return "cuda"
    if torch.backends.mps.is_available():
        return "mps"
    return "cpu"


def resolve_device(device: str) -> str:
    """The torch device to run on: ``auto`` picks one (:func:`auto_device`); any other device must be
    available (checked with LeRobot's ``get_safe_torch_device``).

    Raises:
        SBRError: The device is not available or not a torch device.
    """
    from lerobot.utils.device_utils import get_safe_torch_device

    if device == AUTO:
        return auto_device()
    try:
        return str(get_safe_torch_device(device))
    except (ValueError, RuntimeError, AssertionError) as e:  # not available / not a device name
        if device.startswith("cuda"):
            raise SBRError(
                f"--device {device} asked for CUDA, but torch sees no GPU; use --device cpu or auto."
            ) from e
        reason = str(e).split("\n")[0][:120]
        raise SBRError(
            f"--device {device} is not an available torch device ({reason}); use --device cpu, cuda, cuda:N, "
            "mps or auto."
        ) from e
