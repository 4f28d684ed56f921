"""torch for the package's modules, with triton (where installed) loaded before any renderer.

PyPI's CUDA builds of torch (what ``pip install torch`` takes on Python >= 3.12 here) come with
triton, whose ``libtriton.so`` carries its own LLVM. torch imports it lazily, e.g. when an
optimizer is made or the deterministic flag is set. Loaded *after* Drake's VTK renderer has
loaded Mesa's LLVM (the first rendered frame), triton's static initializers crash the process
(a segmentation fault in ``llvm::DebugCounter``); loaded before, both work. So the modules that
use torch take it from here (``from barrierless.torch_import import torch``), which loads triton
first when it is installed. The CPU build (Python 3.11's here) has no triton: then this is
``import torch``.
"""

from __future__ import annotations

import importlib.util

import torch

if importlib.util.find_spec("triton") is not None:
    try:
        import triton  # noqa: F401  (loaded for its LLVM's sake, see above)
    except Exception:  # noqa: BLE001  a broken triton: torch does without it, and so do we
        pass

__all__ = ["torch"]
