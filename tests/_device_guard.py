"""Catch host/device mixing on a CPU-only machine: a TorchFunctionMode that plays an accelerator.

Inside :class:`DeviceGuard`, ``guard.device`` (``torch.device("meta")``, used only as a marker) stands for
"the model's device". Tensors moved there (``.to(guard.device)``, ``model.to(guard.device)``, a factory called
with ``device=guard.device``) and everything computed from them are labelled *device*; every other tensor
(numpy arrays turned into tensors, factories without a device, ``.cpu()`` results) is *host*. The computation
itself always runs on the CPU. An op that mixes a device tensor with a host tensor of one element or more
raises :class:`DeviceMixError`, as CUDA would; so does ``.numpy()`` on a device tensor. ``x.device`` of a
device tensor reports the marker, so code that derives devices from its inputs (``torch.zeros(...,
device=x.device)``) and code that branches on ``device.type == "cpu"`` take their accelerator paths.

What CUDA allows is allowed: 0-dim host tensors (CPU scalars) in device ops, and indexing a device tensor with
host indices.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import torch
from torch.overrides import TorchFunctionMode
from torch.utils._pytree import tree_flatten, tree_map

DEVICE = torch.device("meta")
_LABEL = "_fsd_on_device"
_CPU = torch.device("cpu")


class DeviceMixError(RuntimeError):
    """An op mixed tensors of the model's device with host tensors."""


def on_device(t: torch.Tensor) -> bool:
    return bool(getattr(t, _LABEL, False))


def _label(t: Any) -> Any:
    if isinstance(t, torch.Tensor):
        try:
            setattr(t, _LABEL, True)
        except (AttributeError, RuntimeError):  # some internal tensors take no attributes
            pass
    return t


def _is_marker(d: Any) -> bool:
    return (isinstance(d, torch.device) and d.type == DEVICE.type) or (
        isinstance(d, str) and d == DEVICE.type
    )


def _alias(t: torch.Tensor) -> torch.Tensor:
    # A new tensor object sharing the data, so that moving a tensor does not relabel the caller's one.
    return t.view_as(t)


def _name(func: Any) -> str:
    return getattr(func, "__qualname__", None) or getattr(func, "__name__", None) or repr(func)


class DeviceGuard(TorchFunctionMode):
    """``with DeviceGuard() as guard: model.to(guard.device); ...``: raises DeviceMixError on mixing."""

    device = DEVICE

    def __init__(self) -> None:
        super().__init__()
        self.ops = 0  # ops seen with at least one device tensor (a test can assert the guard saw the model)

    def move(self, module: torch.nn.Module) -> torch.nn.Module:
        """Label a module's parameters and buffers as on the device (what ``module.to(device)`` does)."""
        for t in (*module.parameters(), *module.buffers()):
            _label(t)
        return module

    def __torch_function__(self, func: Any, types: Any, args: tuple = (), kwargs: dict | None = None) -> Any:
        kwargs = dict(kwargs or {})
        name = _name(func)
        if name in ("TensorBase.device.__get__", "device.__get__") or (
            name.endswith("__get__") and getattr(func, "__self__", None) is torch.Tensor.device
        ):
            t = args[0]
            return DEVICE if on_device(t) else func(*args, **kwargs)
        if name.endswith("__get__") and getattr(func, "__self__", None) is torch.Tensor.is_cpu:
            return False if on_device(args[0]) else func(*args, **kwargs)
        tensors = [x for x in tree_flatten((args, kwargs))[0] if isinstance(x, torch.Tensor)]
        dev = [t for t in tensors if on_device(t)]
        host = [t for t in tensors if not on_device(t) and t.dim() > 0]
        # moves: .to(marker) / .to(cpu) / .cpu() / .cuda()
        if name in ("TensorBase.to", "Tensor.to", "to") and args and isinstance(args[0], torch.Tensor):
            target = kwargs.get("device")
            rest = [a for a in args[1:] if not isinstance(a, torch.dtype | bool)]
            if target is None and rest:
                target = rest[0]
            if isinstance(target, torch.Tensor):
                target = DEVICE if on_device(target) else _CPU
            if target is not None:
                moved_to_device = _is_marker(target)
                clean_args = tuple(_CPU if _is_marker(a) else a for a in args)
                if isinstance(args[1:2] and args[1], torch.Tensor):
                    clean_args = (args[0], args[1].device if not on_device(args[1]) else _CPU, *args[2:])
                kwargs = {k: (_CPU if _is_marker(v) else v) for k, v in kwargs.items()}
                out = func(*clean_args, **kwargs)
                if out is args[0] and not (moved_to_device and isinstance(out, torch.nn.Parameter)):
                    out = _alias(out)  # (a parameter moved by Module.to keeps its identity, as on CUDA)
                if moved_to_device:
                    self.ops += 1
                    return _label(out)
                return out  # to the host
        if name in ("TensorBase.cpu", "Tensor.cpu", "cpu"):
            out = func(*args, **kwargs)
            return _alias(out) if out is args[0] else out
        if name in ("TensorBase.numpy", "Tensor.numpy", "numpy") and dev:
            raise DeviceMixError(
                f"{name}: can't convert a tensor on the model's device to numpy (call .cpu() first)"
            )
        indexing = name.endswith("__getitem__") and args and on_device(args[0])
        if name.endswith("_has_compatible_shallow_copy_type"):
            return func(*args, **kwargs)
        if dev and host and not indexing:
            shapes = ", ".join(str(tuple(t.shape)) for t in host[:3])
            raise DeviceMixError(
                f"{name}: mixes tensors on the model's device with host tensor(s) of shape {shapes}"
            )
        factory_to_device = _is_marker(kwargs.get("device"))
        if "device" in kwargs and _is_marker(kwargs["device"]):
            kwargs["device"] = _CPU
        out = func(*args, **kwargs)
        if dev or factory_to_device:
            self.ops += 1
            in_ids = {id(t) for t in tensors if not on_device(t)}

            def mark(x: Any) -> Any:
                # an in-place op on a host tensor returns that tensor: it was already reported above
                if isinstance(x, torch.Tensor) and id(x) not in in_ids:
                    _label(x)
                return x

            tree_map(mark, out)
        return out


def device_tensors(tree: Any) -> Iterator[torch.Tensor]:
    """The tensors of a nested structure that are labelled as on the model's device."""
    for x in tree_flatten(tree)[0]:
        if isinstance(x, torch.Tensor) and on_device(x):
            yield x
