"""dipcom_drake: diffusion policies for compliant contact-rich manipulation, in Drake."""

__version__ = "0.2.0.dev0"


def _load_triton_before_mesa() -> None:
    """Imports triton (when installed: torch's CUDA wheels install it) before anything renders.
    Both it and Mesa's llvmpipe (the headless camera renderer) carry an LLVM; with Mesa's loaded
    first, a later ``import triton`` (``import torchvision`` does it, through torch._dynamo)
    segfaults the process, so a run that rendered and then loaded a policy crashed. (About
    0.1 s; triton does not import torch.)"""
    import importlib
    import importlib.util
    import sys

    if "triton" not in sys.modules and importlib.util.find_spec("triton") is not None:
        importlib.import_module("triton")


_load_triton_before_mesa()
