"""torch for the package's modules, with triton (where installed) loaded before any renderer.

The package's modules take torch from here (``from barrierless.torch_import import torch``):
importing it runs :func:`barrierless.triton_first.load_triton_first`, so that a process that
takes torch before its first rendered frame has triton's LLVM in place before Mesa's (see
:mod:`barrierless.triton_first`; the renderers call it too). Without triton (torch's CPU build)
this is ``import torch``.
"""

from __future__ import annotations

from barrierless.triton_first import load_triton_first

load_triton_first()

import torch  # noqa: E402  (after triton, see above)

__all__ = ["torch"]
