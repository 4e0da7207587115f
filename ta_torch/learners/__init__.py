"""Low-level learners behind one small interface: ``learner.learn(domain, true_values, log) -> LowLevelResult``.

- ``settings``: ``ValueIteration`` and ``QLearning``, the settings the Hydra group ``low_level`` builds with
  ``_target_`` (``ta_torch.learners.settings.ValueIteration``), and ``LearnerError``;
- ``value_iteration`` (with its sweeps, ``vi_sweep``) and ``qlearning`` (with its tables, ``q_tables``): the learners;
- ``actions``: the near-tie preference, the cost cap and greedy actions; ``result``: ``LowLevelResult``.

This package's ``__init__`` imports nothing: import the module you need.
"""
