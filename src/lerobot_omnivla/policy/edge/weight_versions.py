"""When to rebuild an inference copy of a module: a fingerprint of its tensors' identities and versions."""

from __future__ import annotations

from torch import nn


def state_versions(module: nn.Module) -> tuple:
    """(storage pointer, version counter) of every parameter and buffer of `module`.

    In-place updates (an optimizer step, BatchNorm statistics) bump a tensor's version, and
    `load_state_dict` or `.to()` give new storage, so the fingerprint changes whenever the values may have.
    """
    return tuple((t.data_ptr(), t._version) for t in (*module.parameters(), *module.buffers()))
