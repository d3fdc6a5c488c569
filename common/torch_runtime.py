"""Where and how torch computes: the device, the precision (bf16 autocast where the hardware runs
it natively), the autocast context and the thread count. Shared by Mask-RG and Push-DQN, whose
training and inference loops pick their device and precision the same way."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

import torch


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(name)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(
            f"device '{name}' asked for, but no CUDA device is available; use cpu or auto"
        )
    return device


def resolve_precision(precision: str, device: torch.device) -> str:
    """'bf16' or 'fp32'. auto picks bf16 where the hardware runs it natively: on CPU bf16
    autocast (AMX / AVX-512-BF16) was ~2.5x faster for Mask R-CNN training on our machines."""
    if precision in ("bf16", "fp32"):
        return precision
    if precision != "auto":
        raise ValueError(f"precision must be auto, bf16 or fp32, not {precision!r}")
    return "bf16" if native_bf16(device) else "fp32"


def precision_change(saved: str | None, resolved: str, key: str, stage: str) -> str | None:
    """Why a run must not resume, or None. A run resumes exactly only at the precision it began
    with, and 'auto' resolves by the machine (bf16 on a Xeon with AMX, fp32 on an AVX2-only
    EPYC), so a run moved to another kind of CPU would switch precision halfway. Setting the
    key instead would name another run (it is part of the fingerprint), so the ways on are the
    other kind of machine or a new run. A checkpoint from before the precision was recorded
    (`saved` None) is not checked."""
    if saved is None or saved == resolved:
        return None
    where = "a CPU with AMX or AVX-512-BF16" if saved == "bf16" else "a CPU without bf16 hardware"
    return (
        f"this run began in {saved} and would go on in {resolved} here ({key}; 'auto' picks bf16 "
        "only where the CPU runs it natively, since emulated bf16 is many times slower than "
        f"fp32). Continue it on {where}, or train anew here with `pipelines run {stage} --force` "
        "(this run's checkpoints are then discarded)"
    )


def native_bf16(device: torch.device) -> bool:
    """Whether the device runs bf16 in hardware (a CUDA GPU that supports it; on a CPU,
    oneDNN's check for AVX-512-BF16 or AMX)."""
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())


@contextlib.contextmanager
def autocast(device: torch.device, precision: str) -> Iterator[None]:
    if precision == "bf16":
        with torch.autocast(device_type=device.type, dtype=torch.bfloat16):
            yield
    else:
        yield


def set_threads(threads: int) -> None:
    torch.set_num_threads(threads or os.cpu_count() or 1)
