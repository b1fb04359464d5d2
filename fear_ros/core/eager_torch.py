"""Start-up cost of torch.optim in a process that never compiles: skip the lazy import of torch._dynamo.

``torch.optim.Optimizer``'s ``add_param_group`` (run by every optimizer's constructor), ``zero_grad``,
``state_dict`` and ``load_state_dict`` are wrapped by ``torch._disable_dynamo``, which imports
``torch._dynamo`` on the wrapper's first call only to keep ``torch.compile`` from tracing into them
(torch 2.13: ``torch/_compile.py``). That import (sympy, the FX passes) costs ~1.3 s of CPU here, in every
fear_node and agent_node start, and a fear_ros process compiles nothing. The wrapper caches its
disabled function on the wrapped one (``__dynamo_disable``); caching the plain function there instead makes
the wrapper call it directly, which is what it would call outside a compiled region anyway.

Only fear_ros's own processes call :func:`skip_dynamo_in_optimizer_methods` (node and trainer entry
points), never an import: a program of the user's that imports fear_ros and compiles keeps torch as it is.
``Optimizer.step`` still imports torch._dynamo, at its first call: an optimizer off the fused-Adam fast path
(:mod:`fear_ros.core.gradient_step`; RMSprop, Atari's) pays the import at its first update instead of at
start-up, once.
"""

from __future__ import annotations

import sys

import torch

#: torch.optim.Optimizer's methods behind ``torch._disable_dynamo``.
WRAPPED_METHODS = ("add_param_group", "zero_grad", "state_dict", "load_state_dict")

#: The code of the wrapper ``torch._disable_dynamo`` returns (``functools.wraps`` gives it the wrapped
#: function's names, not its code).
_DISABLE_DYNAMO_WRAPPER = torch._disable_dynamo(lambda: None).__code__


def skip_dynamo_in_optimizer_methods() -> bool:
    """Let :data:`WRAPPED_METHODS` call straight through; True when done, False when left as torch has it.

    Left alone once torch._dynamo is imported (the process may compile: then the wrappers must disable
    it) and when a method is not the wrapper this module knows (another torch version).
    """
    if "torch._dynamo" in sys.modules:
        return False
    wrapped = []
    for name in WRAPPED_METHODS:
        method = getattr(torch.optim.Optimizer, name)
        plain = getattr(method, "__wrapped__", None)
        if plain is None or method.__code__ is not _DISABLE_DYNAMO_WRAPPER:
            return False
        wrapped.append(plain)
    for plain in wrapped:
        setattr(plain, "__dynamo_disable", plain)  # what the wrapper looks up before importing torch._dynamo
    return True
