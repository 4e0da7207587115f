"""Abstract learners behind one interface (``base.AbstractLearner``): completion values of a track's abstract MDP.

The Hydra group ``abstract`` builds one of these with ``_target_``:
- ``AbstractQLearning`` (``abstract=qlearning``): the paper's Algorithm 1, cars running options on the track;
- ``AbstractDP`` (``abstract=dp``): dynamic programming on a model of the options' outcomes (``option_model``).
"""

from ta_torch.abstract.base import AbstractError, AbstractLearner, AbstractResult
from ta_torch.abstract.dp import AbstractDP
from ta_torch.abstract.qlearning import AbstractQLearning

__all__ = ["AbstractDP", "AbstractError", "AbstractLearner", "AbstractQLearning", "AbstractResult"]
