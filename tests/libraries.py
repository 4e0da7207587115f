"""Option libraries the tests share: random values of the right shapes, and one small learned library."""

from __future__ import annotations

import functools

import torch

from ta_torch import option_learning
from ta_torch.domain import GridSpacing
from ta_torch.learners.settings import ValueIteration
from ta_torch.option_learning import learn_library
from ta_torch.options import OptionLibrary
from ta_torch.partition import Partition, PseudoReward


def random_sets(spacing: GridSpacing, partition: Partition, gen: torch.Generator, scale: float = 1.0) -> dict:
    """Option sets of random successor values and true costs in ``[0, scale)`` at the live nodes."""
    return option_learning.random_library(spacing, partition, gen, scale=scale).sets


def random_library(partition: Partition, seed: int = 0) -> OptionLibrary:
    """Random successor values and true costs on a coarse grid (0.25 m): shapes and plumbing, no learning."""
    return option_learning.random_library(GridSpacing(dx=0.25, dy=0.25), partition,
                                          torch.Generator().manual_seed(seed), scale=1.0)


SMALL_SPACING = GridSpacing(dx=0.1, dy=0.1)  # 0.1 m divides a step of 0.4 m: straight paths stay on grid nodes


@functools.cache
def small_library() -> OptionLibrary:
    """A library learned by value iteration on a 0.1 m grid with 3 x 1 x 1 goal sets (lateral thirds of the exit
    edge), learned once per session."""
    return learn_library(SMALL_SPACING, Partition(3, 1, 1), PseudoReward(), ValueIteration())


@functools.cache
def speed_library() -> OptionLibrary:
    """A library learned by value iteration on a 0.1 m grid with 1 x 1 x 2 goal sets (a slow and a fast half of the
    exit speeds), learned once per session: the slow option's true cost is far from the goal-free cost."""
    return learn_library(SMALL_SPACING, Partition(1, 1, 2), PseudoReward(), ValueIteration())
