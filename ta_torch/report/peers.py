"""The peers report: deep RL beside flat and hierarchical learning, one table over every method the sweep ran."""

from __future__ import annotations

from dataclasses import dataclass

from ta_torch.report.jobs import NONE, Row, finished_steps, library_of, method_label, model_cpu
from ta_torch.report.stats import stat
from ta_torch.report.tables import (
    END_TO_END_NOTE,
    Cell,
    Table,
    borrowed_note,
    finished_cell,
    plain,
    stat_cell,
    steps_cell,
)
from ta_torch.track import STANDARD_TRACKS

PEER_ROWS = ("value iteration (flat)", "HRL", "Q-learning (flat)", "dqn", "ppo")  # the peers table's row order


@dataclass
class PeerGroup:
    """One row of the peers table: a track and what ran on it, over the sweep's jobs (``runs``: one dict per lap,
    with ``steps``, ``finished``, ``cpu_s``; a deep agent's seeds are its runs)."""

    track: str
    method: str
    stage: str  # "flat", "hrl" or "peer": the stage of the jobs it reads
    rows: list[Row]
    runs: list[dict]
    env_steps: list[float | None]


def _hrl_name(method: str) -> str:
    """The peers table's name of an HRL stage: ``HRL``, its abstract learner named unless it is the DP on the stored
    option model (the peers experiment's ``method=dp``)."""
    return "HRL" if method == "dp" else f"HRL, {method_label(method)}"


def _flat_env_steps(flat: dict) -> float | None:
    """Q-learning counts its transitions (``updates``); value iteration simulates each node's 9 actions once."""
    if (flat.get("learner") or {}).get("name") == "qlearning" or "updates" in flat:
        return flat.get("updates")
    return 9 * flat["nodes"] if "nodes" in flat else None


def peers_groups(rows: list[Row]) -> list[PeerGroup]:
    """The peers table's rows: per track, each flat learner that ran its own flat stage, each HRL stage (by abstract
    learner), each deep agent; in ``PEER_ROWS`` order within a track, m1-m4 first."""
    groups: dict[tuple[str, str], PeerGroup] = {}

    def add(row: Row, method: str, stage: str, runs: list[dict], env_steps: list[float | None]) -> None:
        group = groups.setdefault((row.track, method), PeerGroup(row.track, method, stage, [], [], []))
        group.rows.append(row)
        group.runs += runs
        group.env_steps += env_steps

    for r in rows:
        flat, peer = r.job.stage("flat"), r.job.stage("peer")
        if flat is not None:  # its own flat stage (a borrowed one is the lender's row)
            add(r, f"{r.job.flat_learner} (flat)", "flat", [flat], [_flat_env_steps(flat)])
        if r.hrl is not None:
            add(r, _hrl_name(r.method), "hrl", [r.hrl], [None])  # library and model: the simulator as a model
        if peer is not None:
            add(r, str(peer.get("agent", "peer")), "peer", list(peer["runs"]),
                [run.get("env_steps") for run in peer["runs"]])
    order = {m: i for i, m in enumerate(PEER_ROWS)}
    tracks = list(dict.fromkeys(r.track for r in rows))
    return sorted(groups.values(), key=lambda g: (
        g.track not in STANDARD_TRACKS, g.track if g.track in STANDARD_TRACKS else "", tracks.index(g.track),
        order.get(g.method, len(order)), g.method))  # m1-m4 by name, then the other tracks as the sweep ran them


def _predict_cell(runs: list[dict]) -> Cell:
    """SB3's plain ``predict(deterministic=True)`` laps of a deep agent: ``finished/runs: their steps``."""
    plain_laps = [run["predict"] for run in runs if "predict" in run]
    if not plain_laps:
        return Cell(NONE, ("",))
    done = [s for s in (finished_steps(p) for p in plain_laps) if s is not None]
    steps = stat_cell(stat(done), "steps")
    text = f"{len(done)}/{len(plain_laps)}" + (f": {steps.text}" if done else "")
    return Cell(text, (f"{len(done)}/{len(plain_laps)}",))


def _budget_cell(peers: list[dict]) -> Cell:
    budgets = {(b["env_steps"], b["cpu_s"]) for b in (p.get("budget") for p in peers) if b}
    if not budgets:
        return Cell(NONE, ("",))
    text = "; ".join(f"{steps:,} steps, {cpu:.0f} s" for steps, cpu in sorted(budgets))
    return Cell(text, (";".join(f"{steps};{cpu}" for steps, cpu in sorted(budgets)),))


def peers_report(rows: list[Row]) -> list[Table]:
    """The peers table (issue 13): lap steps (or not finished), laps finished, environment steps and CPU seconds per
    track and method (DQN, PPO, flat Q-learning, flat value iteration and the HRL stage, its option library's and
    option model's CPU time in columns of their own), the deep agents' budgets and SB3's plain ``predict`` laps, and
    the HRL stage's regret, speed-up and speed-up end to end over the flat baseline of its own flat learner (``Baselines``)."""
    table_rows, sources = [], {}
    for g in peers_groups(rows):
        hrl_rows = g.rows if g.stage == "hrl" else []
        peers = [r.job.stage("peer") for r in g.rows] if g.stage == "peer" else []
        for peer in peers:
            if (peer.get("config") or {}).get("source"):
                sources[g.method] = peer["config"]["source"]
        table_rows.append([
            plain(g.track), plain(g.method), steps_cell(g.runs), finished_cell(g.runs),
            stat_cell(stat(g.env_steps), "count"), stat_cell(stat([run.get("cpu_s") for run in g.runs]), "seconds"),
            stat_cell(stat([library_of(r.hrl).get("cpu_s") for r in hrl_rows]), "seconds"),
            stat_cell(stat([model_cpu(r.hrl) for r in hrl_rows]), "seconds"),
            stat_cell(stat([r.regret for r in hrl_rows]), "percent"),
            stat_cell(stat([r.speedup for r in hrl_rows]), "times"),
            stat_cell(stat([r.speedup_end_to_end for r in hrl_rows]), "times"),
            _budget_cell(peers), _predict_cell(g.runs if peers else []),
        ])
    note = ("Lap steps: the greedy lap from the SPEC start state (over the laps that finished). CPU s: process CPU of "
            "learning (per seed for the deep agents; the HRL row is the abstract stage, its option library and option "
            "model are the next columns). Environment steps: transitions the learner took (Q-learning's updates, the "
            "deep agents' steps per seed); value iteration's are the simulated node-action pairs (9 x nodes, once "
            "each); HRL's library and model are learned from the simulator as a model, not counted. Regret and "
            "speed-up: the HRL lap against the flat baseline of the same track, seed and flat learner (the library's "
            "learner). " + END_TO_END_NOTE + "The deep agents' laps follow the rule of every greedy policy here (a stopped car may not stay "
            "stopped, nor speed up straight into a wall); the last column is SB3's plain predict(deterministic=True) "
            "from the same start.")
    if sources:
        note += " Hyper-parameters: " + "; ".join(f"{m}: {src}" for m, src in sorted(sources.items())) + "."
    note += " " + borrowed_note(rows)
    return [Table("Peers: deep RL beside flat and hierarchical learning",
                  ["track", "method", "lap steps", "laps finished", "env steps", "CPU s", "library CPU s",
                   "option model CPU s", "regret", "speed-up", "speed-up end to end", "budget (per seed)", "SB3 predict laps finished"],
                  table_rows, "peers.csv", note)]
