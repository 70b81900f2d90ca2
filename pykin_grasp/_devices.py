"""Checking a user's ``device=`` before anything is placed on it."""

from __future__ import annotations

import torch


def check_device(device, name: str = "device") -> torch.device:
    """``device`` ("cpu", "cuda", "cuda:N" or a ``torch.device``) as a torch.device that exists here.

    Raises:
        ValueError: not a device name torch knows, or a CUDA device this machine does not have
            (names the devices there are).
        TypeError: neither a string nor a torch.device.
    """
    if not isinstance(device, (str, torch.device)):
        raise TypeError(f"{name} must be a device name such as 'cpu' or 'cuda:0', got {type(device).__name__}")
    try:
        parsed = torch.device(device)
    except RuntimeError as error:
        raise ValueError(f"{name} must be 'cpu', 'cuda' or 'cuda:N', got {device!r}") from error
    if parsed.type == "cpu":
        return parsed
    if parsed.type != "cuda":
        raise ValueError(f"{name} must be 'cpu', 'cuda' or 'cuda:N', got {device!r} (the pipeline runs on the CPU or CUDA)")
    count = torch.cuda.device_count() if torch.cuda.is_available() else 0
    if count == 0:
        raise ValueError(f"{name} {device!r} asks for CUDA, but this machine has no CUDA device; use 'cpu'")
    if parsed.index is not None and parsed.index >= count:
        raise ValueError(f"{name} {device!r}: this machine has {count} CUDA device(s), cuda:0 to cuda:{count - 1}")
    return parsed
