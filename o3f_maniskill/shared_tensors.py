"""`@shared_constant`: tensors that every step reads and none writes, made once per argument tuple.

A step of the O3F layer indexes with the same aranges and fills with the same constants each time;
making them anew costs an allocation a use on CPU and, on CUDA, a host copy that makes the host wait.
The decorated maker runs once per (hashable) argument tuple, outside inference mode, so its tensor is
a normal one that both a rollout (inside inference mode) and an update (outside it) may read. Every
caller shares the one tensor: never modify it in place.
"""

from __future__ import annotations

import functools

import torch


def shared_constant(make):
    """Wrap `make(*args) -> tensor` with an lru cache (64 entries) and `inference_mode(False)`; its
    arguments are passed positionally (they are the cache key)."""

    @functools.lru_cache(maxsize=64)
    @functools.wraps(make)
    def cached(*args):
        with torch.inference_mode(False):
            return make(*args)

    return cached
