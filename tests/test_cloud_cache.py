"""Tests for minireg.cloud_cache: found by tensor, checked by value and version, least recent out."""

import torch

from minireg.cloud_cache import CloudCache


def counting():
    calls = []
    return calls, lambda cloud: calls.append(1) or cloud.sum().item()


def test_reuses_only_an_unchanged_cloud_at_the_same_version():
    calls, compute = counting()
    cache, cloud = CloudCache(4), torch.ones(5, 3)
    assert cache.get(cloud, compute, version=1) == cache.get(cloud, compute, version=1) == 15
    assert len(calls) == 1
    cloud.mul_(2)  # same tensor, new values
    assert cache.get(cloud, compute, version=1) == 30 and len(calls) == 2
    assert cache.get(cloud, compute, version=2) == 30 and len(calls) == 3


def test_drops_the_least_recently_used_and_size_zero_keeps_nothing():
    calls, compute = counting()
    cache, clouds = CloudCache(2), [torch.full((2, 3), float(i)) for i in range(3)]
    for i in (0, 1, 0, 2):  # 1 is the least recently used when 2 arrives
        cache.get(clouds[i], compute)
    assert len(cache) == 2 and len(calls) == 3
    cache.get(clouds[0], compute)
    assert len(calls) == 3
    empty = CloudCache(0)
    empty.get(clouds[0], compute)
    empty.get(clouds[0], compute)
    assert len(empty) == 0 and len(calls) == 5
