"""Q-learning's update against references: the per-entry reduction, the all-goal update, the node values.

And the learner against value iteration: on a small option domain, its options' true costs come close to value
iteration's at the states its greedy options visit.
"""

from __future__ import annotations

import pytest
import torch

import ta_torch.learners.q_tables as qt
from ta_torch.checkpoint import Checkpoint
from ta_torch.domain import GridSpacing, OptionDomain, stall_mask
from ta_torch.grid import interpolate
from ta_torch.learners.actions import ACTION_PREFERENCE, DEFAULT_CAP, greedy
from ta_torch.learners.settings import QLearning, ValueIteration
from ta_torch.option_model import entry_band
from ta_torch.partition import Partition, PseudoReward
from ta_torch.sim import N_ACTIONS

A = N_ACTIONS
CAP = DEFAULT_CAP


def _tables(m: int, g: int, seed: int, seen_share: float = 0.5) -> qt.NodeTables:
    """Tables over ``m`` nodes (the first ``m // 5`` stopped) with random known entries and consistent node values."""
    gen = torch.Generator().manual_seed(seed)
    speed = torch.where(torch.arange(m) < m // 5, 0.0, 0.2).double()
    t = qt.NodeTables(torch.zeros(m, A, g), torch.zeros(m, A, g), torch.zeros(m, A, dtype=torch.bool),
                  torch.full((m, g), qt.UNKNOWN_ACTION, dtype=torch.uint8), torch.zeros(m, g), torch.zeros(m, g),
                  torch.full((m, g), float("inf")), torch.full((m, g), float("inf")), torch.zeros(m, dtype=torch.bool),
                  stall_mask(speed))
    t.seen[:] = (torch.rand(m, A, generator=gen) < seen_share) & ~t.banned
    # values on a coarse lattice, so that exact ties between actions occur
    t.q[:] = torch.where(t.seen[:, :, None], torch.randint(1, 6, (m, A, g), generator=gen).float(), 0.0)
    t.q_true[:] = torch.where(t.seen[:, :, None], torch.rand(m, A, g, generator=gen) * 5, 0.0)
    t.recompute(torch.arange(m * g))
    t.known[:] = (t.seen & ~t.banned).any(1)
    _blank_unknown(t)
    return t


def _blank_unknown(t: qt.NodeTables) -> None:
    unknown = ~t.known
    t.v[unknown], t.v_true[unknown], t.shifted[unknown], t.second[unknown] = 0.0, 0.0, float("inf"), float("inf")
    t.best[unknown] = qt.UNKNOWN_ACTION


def _node_values_from_scratch(t: qt.NodeTables) -> dict[str, torch.Tensor]:
    """Every node's greedy action and values, compared afresh over its known allowed actions."""
    shifted = (t.q - ACTION_PREFERENCE[None, :, None]).masked_fill((t.banned | ~t.seen)[:, :, None], float("inf"))
    key, best = shifted.min(1)
    known = (t.seen & ~t.banned).any(1)
    out = {"known": known, "best": best.to(torch.uint8), "shifted": key,
           "second": shifted.scatter(1, best[:, None], float("inf")).amin(1),
           "v": t.q.gather(1, best[:, None]).squeeze(1), "v_true": t.q_true.gather(1, best[:, None]).squeeze(1)}
    out["best"][~known], out["v"][~known], out["v_true"][~known] = qt.UNKNOWN_ACTION, 0.0, 0.0
    return out


def _assert_node_values_exact(t: qt.NodeTables) -> None:
    ref = _node_values_from_scratch(t)
    bound = ref.pop("second")
    for name, want in ref.items():
        assert torch.equal(getattr(t, name), want), name
    assert bool((t.second <= bound).all())  # a lower bound of the other actions' least key


def _batch(t: qt.NodeTables, n_cars: int, seed: int):
    """A batch of contributions with many repeated entries: cars at corners of few nodes, allowed actions."""
    gen = torch.Generator().manual_seed(seed)
    m, _, g = t.q.shape
    node = torch.randint(0, m, (n_cars, 4), generator=gen)
    allowed = ~t.banned[node[:, 0]]
    action = torch.multinomial(allowed.float(), 1, generator=gen).squeeze(1)
    action = torch.where(t.banned[node, action[:, None]].any(1), 2, action)  # 2 (speed up) is never banned
    w = torch.rand(n_cars, 4, generator=gen)
    w /= w.sum(1, keepdim=True)
    td = [torch.randn(n_cars, g, generator=gen), torch.randn(n_cars, g, generator=gen)]
    target = [1 + 5 * torch.rand(n_cars, g, generator=gen), 1 + 5 * torch.rand(n_cars, g, generator=gen)]
    entry = (node * A + action[:, None]).view(-1)
    car = torch.arange(n_cars).repeat_interleave(4)
    return entry, w.view(-1), car, td, target


def test_update_reduces_repeated_entries_like_a_loop():
    t = _tables(12, 3, seed=0)
    q0, q_true0, seen0 = t.q.clone(), t.q_true.clone(), t.seen.clone()
    entry, weight, car, td, target = _batch(t, 200, seed=1)  # 800 contributions on 12 x 9 entries
    alpha = 0.3
    t.update(entry, weight, car, td, target, alpha, CAP)
    for table, before, j in ((t.q, q0, 0), (t.q_true, q_true0, 1)):
        want = before.clone().view(-1, before.shape[2])
        for e in entry.unique().tolist():
            k = entry == e
            w = weight[k].double()[:, None]
            if seen0.view(-1)[e]:
                step = alpha * (w * td[j][car[k]].double()).sum(0) / max(1.0, float(w.sum()))
                want[e] = (want[e].double() + step).clamp(0, CAP).float()
            else:
                want[e] = ((w * target[j][car[k]].double()).sum(0) / w.sum()).clamp(0, CAP).float()
        assert torch.allclose(table.view(-1, table.shape[2]), want, atol=1e-5), j
    assert bool(t.seen.view(-1)[entry].all())
    _assert_node_values_exact(t)


def test_all_goal_update_equals_per_goal_updates():
    g = 4
    t = _tables(10, g, seed=2)
    entry, weight, car, td, target = _batch(t, 120, seed=3)
    singles = []
    for j in range(g):
        s = qt.NodeTables(t.q[:, :, j:j + 1].clone(), t.q_true[:, :, j:j + 1].clone(), t.seen.clone(),
                      t.best[:, j:j + 1].clone(), t.v[:, j:j + 1].clone(), t.v_true[:, j:j + 1].clone(),
                      t.shifted[:, j:j + 1].clone(), t.second[:, j:j + 1].clone(), t.known.clone(), t.banned)
        s.update(entry, weight, car, [x[:, j:j + 1] for x in td], [x[:, j:j + 1] for x in target], 0.5, CAP)
        singles.append(s)
    t.update(entry, weight, car, td, target, 0.5, CAP)
    for name in ("q", "q_true", "best", "v", "v_true", "shifted", "second"):
        assert torch.equal(getattr(t, name), torch.cat([getattr(s, name) for s in singles], -1)), name


@pytest.mark.parametrize("starts", ["jitter", "nodes"])
def test_node_values_stay_exact_through_learning(monkeypatch, starts):
    # the incremental node values equal a comparison of every node's actions afresh, after every update
    checked = []
    absorb = qt.NodeTables.absorb

    def absorb_and_check(self, entry, new, new_true):
        absorb(self, entry, new, new_true)
        _assert_node_values_exact(self)
        checked.append(len(entry))

    monkeypatch.setattr(qt.NodeTables, "absorb", absorb_and_check)
    domain = OptionDomain(False, GridSpacing(dx=0.25, dy=0.25), Partition(2, 2, 1), PseudoReward())
    QLearning(n_cars=256, n_steps=30, steps_per_tile=20, starts=starts, sweeps=2, rollout_len=2, bootstrap="nodes",
              seed=4, options={}).learn(domain, True)  # these settings on the option domain too
    assert len(checked) >= 50 and sum(checked) > 5000


def _greedy_runs(domain, q, local, goal, limit=60):
    """Run options ``goal (N,)`` greedily on ``q`` from option-frame states ``local (N, 4)`` in the option domain:
    every state visited ``(K, 4)`` with its run ``(K,)``, and each run's steps ``(N,)`` (``limit``: cut off)."""
    state, steps = local.clone(), torch.full((len(goal),), limit)
    idx = torch.arange(len(goal))
    visited, runs = [], []
    for t in range(limit):
        if len(idx) == 0:
            break
        s = state[idx]
        visited.append(s)
        runs.append(idx)
        action = greedy(interpolate(q, domain.grid.locate(s), goal[idx]), s[:, 3])
        tr = domain.step(s, torch.zeros(len(idx), dtype=torch.long), action)
        state[idx] = tr.state
        done = tr.terminal >= 0
        steps[idx[done]] = t + 1
        idx = idx[~done]
    return torch.cat(visited), torch.cat(runs), steps


def _true_cost(domain, v_true, states, goal):
    return interpolate(v_true[:, :, None], domain.grid.locate(states), goal)[:, 0]


def test_exploring_start_sweeps_reach_value_iterations_true_costs_where_the_options_drive():
    # the option library's learner (node starts in sweeps, node values) on a small straight domain: after 12 sweeps
    # its options drive from every entry state as value iteration's do, and its true costs at every state they
    # visit are value iteration's (nodes far from their paths may still differ)
    domain = OptionDomain(False, GridSpacing(dx=0.125, dy=0.125), Partition(3, 1, 1), PseudoReward())
    settings = {"starts": "nodes", "sweeps": 12, "rollout_len": 1, "alpha": 1.0, "bootstrap": "nodes"}
    learned = QLearning(n_cars=2048, seed=0, options=settings).learn(domain, true_values=True)
    exact = ValueIteration(tol=1e-5).learn(domain, true_values=True)
    local, _ = entry_band(domain.grid, corners=False)  # the nodes entry states snap to
    g = domain.n_goals
    start, goal = local.repeat_interleave(g, 0), torch.arange(g).repeat(len(local))
    states, run, steps = _greedy_runs(domain, learned.q, start, goal)
    _, _, vi_steps = _greedy_runs(domain, exact.q, start, goal)
    assert bool((vi_steps < 60).all()) and torch.equal(steps, vi_steps)
    gap = (_true_cost(domain, learned.v_true, states, goal[run]) - _true_cost(domain, exact.v_true, states, goal[run]))
    assert float(gap.abs().max()) < 0.01  # steps
    # and the true cost promises what the option then takes
    promised = _true_cost(domain, learned.v_true, start, goal)
    assert float((promised - steps).abs().mean()) < 0.5


def test_node_start_learning_resumes_from_its_checkpoint_to_the_same_result(tmp_path, monkeypatch):
    domain = OptionDomain(True, GridSpacing(dx=0.25, dy=0.25), Partition(2, 1, 1), PseudoReward())
    learner = QLearning(n_cars=512, seed=1, options={"starts": "nodes", "sweeps": 2, "rollout_len": 2, "alpha": 1.0,
                                                     "bootstrap": "nodes"})
    straight = learner.learn(domain, true_values=True)
    saves = []
    save = Checkpoint.save

    def save_then_die(self, tensors, state):
        save(self, tensors, state)
        saves.append(state["step"])
        if len(saves) == 5:
            raise KeyboardInterrupt  # killed right after its fifth checkpoint

    monkeypatch.setattr(Checkpoint, "save", save_then_die)
    with pytest.raises(KeyboardInterrupt):
        learner.learn(domain, true_values=True, checkpoint=Checkpoint(tmp_path / "ql.safetensors", every_s=0.0))
    monkeypatch.setattr(Checkpoint, "save", save)
    resumed = learner.learn(domain, true_values=True, checkpoint=Checkpoint(tmp_path / "ql.safetensors", every_s=1e9))
    assert resumed.stats["resumed_at"] == saves[-1] > 0
    assert torch.equal(resumed.q, straight.q) and torch.equal(resumed.v_true, straight.v_true)
