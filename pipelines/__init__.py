"""The pipeline runner: typed configs, fingerprinted, cached, resumable stages."""

import importlib.util

# Mesa's llvmpipe (headless GL for MuJoCo) and Triton (shipped with CUDA builds of torch) each
# bring their own LLVM: importing triton after a GL context exists segfaults (torchvision imports
# it through torch._dynamo). Imported first, both work. 0.1 s, and only where triton is installed.
if importlib.util.find_spec("triton") is not None:
    import triton  # noqa: F401
