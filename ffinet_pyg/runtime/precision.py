"""Mixed precision (``--amp``) and compilation (``--compile``)."""

from __future__ import annotations

import os
from typing import Optional

import torch

from ..errors import UserError

#: ``--amp`` values: no autocast, bfloat16 autocast (CPU and CUDA), float16 autocast with loss
#: scaling (CUDA; on CPU it falls back to bfloat16, which needs no scaling).
AMP_MODES = ("off", "bf16", "fp16")


def native_bf16(device: torch.device) -> Optional[bool]:
    """Whether ``device`` computes in bf16 natively: a CUDA GPU that supports it, a CPU with
    AVX512-BF16 or AMX. Without it torch emulates bf16 products through float32 conversions: on a
    Xeon with AVX-512 but neither, a ``[1700, 128] x [128, 1792]`` product took 25.5 ms in bf16
    against 8.6 ms in float32 (2026-12-16), where AMX made it 7x faster than float32. None where
    torch cannot say."""
    if device.type == "cuda":
        return bool(torch.cuda.is_bf16_supported())
    if device.type != "cpu":
        return None
    checks = [getattr(torch.cpu, name, None) for name in ("_is_avx512_bf16_supported", "_is_amx_tile_supported")]
    if any(c is None for c in checks):
        return None
    try:
        return any(bool(c()) for c in checks)
    except RuntimeError:
        return None


class Precision:
    """The autocast (and, for fp16, the loss scaler) that ``--amp`` asks for on ``device``."""

    def __init__(self, amp: str, device: torch.device) -> None:
        if amp not in AMP_MODES:
            raise UserError(f"--amp must be one of {', '.join(AMP_MODES)}, got {amp!r}")
        if amp == "fp16" and device.type != "cuda":
            print(f"note: --amp fp16 needs CUDA; using bf16 on {device.type}", flush=True)
            amp = "bf16"
        self.amp, self.device = amp, device
        self.dtype = {"bf16": torch.bfloat16, "fp16": torch.float16}.get(amp)
        if amp == "bf16" and native_bf16(device) is False:
            print(f"note: this {device.type.upper()} has no native bf16 arithmetic (on CPU: AVX512-BF16 or AMX); "
                  "--amp bf16 is emulated here and runs slower than float32", flush=True)
        self.scaler = torch.amp.GradScaler(device.type, enabled=amp == "fp16")

    def autocast(self):
        return torch.autocast(self.device.type, dtype=self.dtype or torch.float32, enabled=self.dtype is not None)

    def inference_model(self, model: torch.nn.Module) -> torch.nn.Module:
        """``model`` as evaluate and predict run it. Under bf16 its weights are cast to bf16 once,
        in place, and its forward runs without autocast: the model's inputs are cast where they
        enter (geometry stays float32 until it is relative) and trajectories are summed in float32.
        Autocast instead recasts every weight in every forward and runs norms in float32, which made
        a batch-1 forward on CPU slower than float32 (measured 2026-12-15 on a CPU with AMX).
        fp16 keeps autocast (its norms need float32); no amp returns the model as it is."""
        if self.amp == "bf16":
            return model.to(torch.bfloat16)
        return model

    def forward_context(self, model: torch.nn.Module):
        """The context a forward of ``model`` runs in: none when its weights are already in this
        precision's dtype (:meth:`inference_model`), else :meth:`autocast`."""
        import contextlib

        param = next(model.parameters(), None)
        if self.dtype is not None and param is not None and param.dtype == self.dtype:
            return contextlib.nullcontext()
        return self.autocast()


class CompiledModel(torch.nn.Module):
    """``torch.compile(module)``, run as the module itself wherever compiling fails.

    The first call compiles; if that raises (no C++ compiler for inductor on CPU, an op the
    backend cannot trace, ...), the reason is printed once and every call runs the module
    eagerly. After one successful compiled call, errors are the model's and are raised.
    ``FFINET_COMPILE_BACKEND`` picks another backend (``eager``, ``aot_eager``: what tests use).
    """

    def __init__(self, module: torch.nn.Module) -> None:
        super().__init__()
        self.module = module
        backend = os.environ.get("FFINET_COMPILE_BACKEND", "inductor")
        # kept out of the module tree (a plain attribute), so parameters are registered once
        self.__dict__["_compiled"] = torch.compile(module, dynamic=True, backend=backend)
        self._proven = False

    def forward(self, *args, **kwargs):
        if self._compiled is None:
            return self.module(*args, **kwargs)
        try:
            out = self._compiled(*args, **kwargs)
        except Exception as exc:
            if self._proven:
                raise
            print(f"note: --compile failed ({type(exc).__name__}: {str(exc).strip().splitlines()[0][:200]}); "
                  "running the model uncompiled", flush=True)
            self.__dict__["_compiled"] = None
            return self.module(*args, **kwargs)
        self._proven = True
        return out


def maybe_compile(module: torch.nn.Module, enabled: bool) -> torch.nn.Module:
    return CompiledModel(module) if enabled else module
