"""Rendering (MuJoCo on Mesa) and torch in one process.

Mesa's llvmpipe (headless GL) and Triton (shipped with CUDA builds of torch) each bring their
own LLVM: importing triton after a GL context exists segfaults, and torchvision imports it
lazily through torch._dynamo, possibly long after the first render. Imported first, both work.
A process that renders and runs torch calls `import_triton_before_gl()` before its first GL
context: the push environment's builder, the CLI and the test session do.
"""

from __future__ import annotations

import importlib.util


def import_triton_before_gl() -> bool:
    """Import triton now where it is installed (0.1 s; it does not import torch). Returns
    whether it is installed."""
    if importlib.util.find_spec("triton") is None:
        return False
    import triton  # noqa: F401

    return True
