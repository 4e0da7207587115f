"""Option libraries the tests share: random values of the right shapes, and one small learned library."""

from __future__ import annotations

import functools

import torch

from ta_torch.domain import GridSpacing, live_nodes
from ta_torch.learners import ValueIteration
from ta_torch.options import OptionLibrary, OptionSet, SuccessorPolicy, Table, learn_library
from ta_torch.partition import Partition, PseudoReward


def random_sets(spacing: GridSpacing, partition: Partition, gen: torch.Generator, scale: float = 1.0) -> dict:
    """Option sets of random successor values and true costs at the live nodes (value iteration's form)."""
    sets = {}
    for kind in ("S", "L"):
        grid = spacing.tile_grid(kind == "L")
        live = live_nodes(grid, kind == "L")
        g = partition.n_cells
        succ = Table(live, torch.rand(len(live), g, generator=gen) * scale, (g,))
        true = Table(live, torch.rand(len(live), g, generator=gen) * scale, (g,))
        sets[kind] = OptionSet(kind, grid, SuccessorPolicy(grid, succ), true)
    return sets


def random_library(partition: Partition, seed: int = 0) -> OptionLibrary:
    """Random successor values and true costs on a coarse grid (0.25 m): shapes and plumbing, no learning."""
    spacing = GridSpacing(dx=0.25, dy=0.25)
    sets = random_sets(spacing, partition, torch.Generator().manual_seed(seed))
    return OptionLibrary(spacing, partition, PseudoReward(), {"name": "random"}, sets)


@functools.cache
def small_library() -> OptionLibrary:
    """A library learned by value iteration on a 0.125 m grid with 3 x 1 x 1 goal sets (learned once per session)."""
    return learn_library(GridSpacing(dx=0.125, dy=0.125), Partition(3, 1, 1), PseudoReward(), ValueIteration())
