"""The toy sweep's column sorts: the sorting network equals ``torch.sort`` exactly."""

from __future__ import annotations

import pytest
import torch

from tqc_rl.toy.sorting import (
    column_sort,
    compiled_network_sort,
    network_sort,
    odd_even_merge_comparators,
    torch_sort,
)


@pytest.mark.parametrize("n", [1, 2, 3, 7, 25, 50, 64, 65])
def test_network_sort_equals_torch_sort_with_ties_and_infinities(n: int) -> None:
    generator = torch.Generator().manual_seed(n)
    values = torch.randint(-5, 5, (n, 300), generator=generator).float()  # many ties
    values[:, :100] = torch.randn(n, 100, generator=generator)
    values[0, 0], values[-1, 1] = float("inf"), -float("inf")
    assert torch.equal(network_sort(values), torch_sort(values))


def test_comparators_are_ordered_pairs_within_range() -> None:
    comparators = odd_even_merge_comparators(50)
    assert all(0 <= low < high < 50 for low, high in comparators)
    # Batcher's network for 64 inputs has 543 compare-exchanges; dropping padding leaves fewer.
    assert len(odd_even_merge_comparators(64)) == 543 and len(comparators) < 543


def test_column_sort_picks_the_network_on_cpu_and_rejects_unknown_modes() -> None:
    assert column_sort("torch", torch.device("cpu")) is torch_sort
    assert column_sort("auto", torch.device("cpu")) is compiled_network_sort
    assert column_sort("auto", torch.device("meta")) is torch_sort  # other devices
    with pytest.raises(ValueError, match="atom_sort must be one of"):
        column_sort("quick", torch.device("cpu"))
