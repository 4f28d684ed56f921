"""triton, where it is installed, loaded before Drake's VTK renderer (Mesa's LLVM).

PyPI's torch builds for Linux (the CUDA ones, what ``pip install torch`` takes on any Python
unless a CPU wheel lies at hand, as Python 3.11's does on this project's machines) come with
triton, whose ``libtriton.so`` carries its own LLVM. torch imports triton lazily, e.g. when an
optimizer is made or the deterministic flag is set. Loaded *after* Drake's VTK renderer has
loaded Mesa's LLVM (at the first rendered frame), triton's static initializers crash the
process (a segmentation fault in ``llvm::DebugCounter``); loaded before, both work. So
:func:`load_triton_first` runs wherever the package makes a VTK renderer and wherever it takes
torch (:mod:`barrierless.torch_import`); without triton it does nothing.
"""

from __future__ import annotations

import functools
import importlib.util
import warnings


@functools.cache
def load_triton_first() -> None:
    """Imports triton if it is installed (once; 0.2 s where it is, nothing where it is not)."""
    if importlib.util.find_spec("triton") is None:
        return
    try:
        import triton  # noqa: F401  (loaded for its LLVM's sake, see the module docstring)
    except Exception as error:  # noqa: BLE001  a broken triton: torch does without it
        warnings.warn(
            f"triton is installed but does not import ({error!r}); if torch imports it after "
            "a frame was rendered, the process may crash",
            RuntimeWarning,
            stacklevel=2,
        )
