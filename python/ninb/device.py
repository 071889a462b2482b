"""Which torch device ninb runs on: the one check of a ``device`` argument.

Accepted: ``"cpu"``, ``"cuda"`` / ``"cuda:N"``, ``"mps"``, ``"auto"`` (the first CUDA GPU if
torch sees one, else the CPU) or a :class:`torch.device`. A malformed string, or an
accelerator that this torch build or machine does not have, raises
:class:`~ninb.errors.NinbValueError` naming the argument, before any model loads.

On the CPU, ninb's native kernels (SLERP reference, keyframe weights) run on numpy arrays;
on any other device their torch equivalents run on the device's tensors, so nothing in the
sampling loop goes back to the host. Random streams differ between devices (torch's CPU and
CUDA generators are different algorithms): the same seed gives the same samples on the same
kind of device.
"""

from __future__ import annotations

import re
from typing import TYPE_CHECKING, Union

from .errors import NinbValueError

if TYPE_CHECKING:  # torch is imported when a device is resolved, not with this module
    import torch

__all__ = ["DEVICE_HELP", "parse_device", "device_option", "resolve_device", "DeviceArg"]

DeviceArg = Union[str, "torch.device", None]

DEVICE_HELP = "torch device: cpu, cuda, cuda:N, mps, or auto (a CUDA GPU if there is one, else cpu)"

_SPEC = re.compile(r"(cpu|cuda|mps|auto)(?::([0-9]{1,4}))?")


def parse_device(text: str, name: str = "device") -> str:
    """Check the spelling of a device string (no torch import); returns it normalised
    (lower case, no spaces). Raises :class:`NinbValueError` naming ``name``."""
    if not isinstance(text, str):
        raise NinbValueError(f"{name}: expected a device name such as 'cpu' or 'cuda', got {type(text).__name__}")
    v = text.strip().lower()
    m = _SPEC.fullmatch(v)
    if not m or (m.group(2) is not None and m.group(1) in ("auto", "cpu")):
        raise NinbValueError(f"{name}: {text!r} is not a device (expected cpu, cuda, cuda:N, mps or auto)")
    return v


def device_option(text: str) -> str:
    """``parse_device`` as an argparse ``type=`` (argparse names the option in the message)."""
    import argparse

    try:
        return parse_device(text)
    except NinbValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a device (expected cpu, cuda, cuda:N, mps or auto)") from None


def resolve_device(value: DeviceArg = "cpu", name: str = "device") -> "torch.device":
    """The :class:`torch.device` for ``value`` (``None`` means ``"cpu"``), checked to exist here."""
    import torch

    if value is None:
        return torch.device("cpu")
    if isinstance(value, torch.device):
        spec = str(value)
    else:
        spec = parse_device(value, name)
    if spec == "auto":
        return torch.device("cuda") if torch.cuda.is_available() else torch.device("cpu")
    dev = torch.device(spec)
    if dev.type == "cpu":
        return torch.device("cpu")
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            why = "this torch build has no CUDA" if torch.version.cuda is None else "no CUDA GPU is visible"
            raise NinbValueError(f"{name}: {spec!r} requested but CUDA is not available ({why}); use 'cpu' or 'auto'")
        n = torch.cuda.device_count()
        if dev.index is not None and dev.index >= n:
            raise NinbValueError(f"{name}: {spec!r} requested but only {n} CUDA device(s) are visible "
                                 f"(cuda:0 to cuda:{n - 1})")
        return dev
    if dev.type == "mps":
        mps = getattr(torch.backends, "mps", None)
        if mps is None or not mps.is_available():
            raise NinbValueError(f"{name}: 'mps' requested but the Metal backend is not available; use 'cpu'")
        return dev
    raise NinbValueError(f"{name}: device type {dev.type!r} is not supported (expected cpu, cuda or mps)")
