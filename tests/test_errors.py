"""Bad configs fail in ``ta_torch.app.plan`` (before any learning) with one error that teaches.

Each case composes the real Hydra config with one bad override and expects exactly one exception, a
``ValueError`` or ``MemoryError`` subclass raised without a chained traceback, whose message names the key (or
tile) and says what would be accepted. ``plan`` must also be fast: it validates, it does not learn (measured in
this thread's CPU seconds, which a busy machine does not inflate as it does wall-clock time).
"""

from __future__ import annotations

import time

import hydra
import pytest
import torch
from hydra.errors import ConfigCompositionException, MissingConfigException

import ta_torch.app
import ta_torch.memory
from ta_torch.memory import MemoryBudgetError

# A plan() that only validates takes ~0.02 s of CPU on one thread; learning anything would take seconds.
PLAN_BUDGET_S = 1.0
TOTAL_BUDGET_S = 3.0


def case(overrides, error, match, marks=()):
    """A bad config: its overrides, the error class expected and a regex its message must match."""
    overrides = [overrides] if isinstance(overrides, str) else overrides
    return pytest.param(overrides, error, match, id=" ".join(overrides), marks=marks)


POSITIVE = r"must be a positive integer \(1, 2, \.\.\.\); got"

BAD_CONFIGS = [
    # tracks
    case("track.tiles=SSXS", ValueError,
         r"track\.tiles: tile 2 is 'X', an unknown tile letter; use S \(straight\), L \(left\), R \(right\)"),
    case("track.tiles=", ValueError, r"track\.tiles must be a non-empty string of S, L, R; got ''"),
    case("track.tiles=''", ValueError, r"track\.tiles must be a non-empty string of S, L, R; got ''"),
    case("track.tiles=LLLLL", ValueError, r"tile 4 \('L'\) overlaps tile 0 \('L'\) near .*tiles must not overlap"),
    case("track.closed=true", ValueError,
         r"track 'SSSLSSSS' is declared closed but its last exit pose .* set track\.closed=false or fix the tiles"),
    case("track.start=[0,0,5]", ValueError, r"track\.start heading must be a multiple of 10 degrees; got 5"),
    case(["track=random", "track.n_tiles=0"], ValueError,
         r"^track\.tiles: track\.n_tiles must be a whole number from 1 to 400; got 0$"),
    case(["track=random", "track.n_tiles=13", "track.closed=true"], ValueError,
         r"track\.closed=true: no closed track has 13 tiles \(a lap has an even number of tiles, 4 or more\)"),
    case(["stages.flat=false", "stages.hrl=false"], ValueError,
         r"stages\.flat, stages\.hrl and stages\.peer are all false: nothing to run"),
    case(["track=random", "track.seed=x"], ValueError, r"track\.seed must be a whole number; got 'x'"),
    # partition
    case("partition.n_u=0", ValueError, r"partition\.n_u must be a positive integer \(1, 2, \.\.\.\); got 0"),
    case("partition.n_v=-1", ValueError, r"partition\.n_v must be a positive integer \(1, 2, \.\.\.\); got -1"),
    case("partition.n_v=5", ValueError, r"partition\.n_v=5 exceeds the 4 velocities .*; use 1\.\.4"),
    # grid spacing
    case("grid.dx=0", ValueError, r"grid\.dx must be a positive number; got 0"),
    case("grid.dh_deg=-5", ValueError, r"grid\.dh_deg must be a positive number; got -5"),
    case("grid.dh_deg=7", ValueError,
         r"grid\.dh_deg=7 is inconsistent with the action lattice: it must divide 10\.0 degrees "
         r"\(e\.g\. 10\.0, 5\.0\)"),
    case("grid.dv=0.03", ValueError,
         r"grid\.dv=0\.03 is inconsistent with the action lattice: it must divide 0\.1 m per step"),
    case("grid.dx=0.07", ValueError, r"grid\.dx=0\.07 must divide 0\.5 m .*\(e\.g\. 0\.05, 0\.1, 0\.25\)"),
    # learners
    case("low_level._target_=ta_torch.learners.Nope", ValueError,
         r"low_level\._target_='ta_torch\.learners\.Nope' cannot be imported"
         r".*choose one of value_iteration, qlearning"),
    case("abstract._target_=ta_torch.abstract.Nope", ValueError,
         r"abstract\._target_='ta_torch\.abstract\.Nope' cannot be imported.*choose one of qlearning"),
    case(["low_level=qlearning", "low_level.alpha=0"], ValueError, r"low_level\.alpha must be in \(0, 1\]; got 0"),
    # step limits
    case("eval.max_steps=0", ValueError, r"eval\.max_steps must be a positive integer \(1, 2, \.\.\.\); got 0"),
    case("low_level.max_sweeps=0", ValueError, r"low_level\.max_sweeps " + POSITIVE + " 0"),
    case(["low_level=qlearning", "low_level.n_steps=0"], ValueError, r"low_level\.n_steps " + POSITIVE + " 0"),
    case("abstract.option_step_limit=0", ValueError, r"abstract\.option_step_limit " + POSITIVE + " 0"),
    case("abstract.precompute=maybe", ValueError, r"abstract\.precompute must be true or false; got 'maybe'"),
    case(["track.tiles=" + "S" * 250, "abstract.failure_cost=1000"], ValueError,
         r"abstract\.failure_cost=1000 is below what the rest of a lap of this 250-tile track can cost \(5 steps a "
         r"tile: 1250\), so the abstract learner would prefer failing an option to driving on; set "
         r"abstract\.failure_cost=12500 \(or more\)"),
    case("resume=maybe", ValueError, r"resume='maybe': must be true or false"),
    case(["abstract=qlearning", "abstract.explore_cars=0"], ValueError, r"abstract\.explore_cars " + POSITIVE + " 0"),
    case(["abstract=qlearning", "abstract.threads=0"], ValueError, r"abstract\.threads " + POSITIVE + " 0"),
    case("abstract.threads=-2", ValueError, r"abstract\.threads " + POSITIVE + " -2"),
    # memory
    case(["low_level=qlearning", "low_level.n_cars=10000000000"], MemoryBudgetError,
         r"the flat stage needs about [\d.]+ GiB .*10000000000 cars [\d.]+ GiB.* GiB is available; "
         r"use fewer cars \(low_level\.n_cars\)"),
    case(["low_level=qlearning", "low_level.n_cars=10000000000", "stages.flat=false"], MemoryBudgetError,
         r"the library stage needs about [\d.]+ GiB .* use fewer cars \(low_level\.n_cars\).*stages\.hrl=false"),
    case(["abstract=qlearning", "abstract.n_cars=10000000000", "stages.flat=false"], MemoryBudgetError,
         r"the abstract stage needs about [\d.]+ GiB .* use fewer cars \(abstract\.n_cars\)"),
    # everything else
    case("pseudo_reward.mode=weird", ValueError, r"pseudo_reward\.mode must be 'graded' or 'constant'; got 'weird'"),
    case("+stages.unknown=true", ValueError, r"stages\.unknown is not a stage; the stages are flat, hrl, peer"),
    case("threads=0", ValueError, r"threads must be a positive integer \(1, 2, \.\.\.\); got 0"),
]

@pytest.fixture(scope="module")
def compose():
    """``compose(overrides)`` on the project's config, with Hydra initialised once and torch on one thread."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    with hydra.initialize_config_dir(config_dir=ta_torch.app.CONF_DIR, version_base="1.3"):
        yield lambda overrides: hydra.compose("config", overrides=overrides)
    torch.set_num_threads(threads)


@pytest.fixture(autouse=True)
def machine_with_24_gib(monkeypatch):
    """The same memory on every machine (and one where /proc/meminfo cannot be read), so cases do not depend on it."""
    monkeypatch.setattr(ta_torch.memory, "available_bytes", lambda: 24 * 2**30)


@pytest.mark.parametrize(("overrides", "error", "match"), BAD_CONFIGS)
def test_bad_config_fails_in_plan(compose, overrides, error, match):
    cfg = compose(overrides)
    start = time.thread_time()
    with pytest.raises((ValueError, MemoryError)) as info:
        ta_torch.app.plan(cfg)
    cpu_s = time.thread_time() - start
    err = info.value
    assert isinstance(err, error), f"{type(err).__name__} is not a {error.__name__}: {err}"
    assert info.match(match)
    if isinstance(err, MemoryError):
        assert "only 24.0 GiB is available" in str(err)
    # one error, not a chain: no "During handling of the above exception, another exception occurred"
    assert err.__cause__ is None and (err.__context__ is None or err.__suppress_context__), repr(err.__context__)
    assert "\n" not in str(err), "one line that teaches, not a dump"
    assert cpu_s < PLAN_BUDGET_S, f"plan() took {cpu_s:.2f} CPU s to refuse a bad config: it should only validate"


def test_bad_configs_fail_fast_in_total(compose):
    """Every bad config's plan() together (Hydra's composing aside) takes a few CPU seconds at most."""
    configs = {" ".join(p.values[0]): compose(p.values[0]) for p in BAD_CONFIGS if not p.marks}
    cpu_s = {}
    for name, cfg in configs.items():
        start = time.thread_time()
        with pytest.raises((ValueError, MemoryError)):
            ta_torch.app.plan(cfg)
        cpu_s[name] = time.thread_time() - start
    assert sum(cpu_s.values()) < TOTAL_BUDGET_S, cpu_s


@pytest.mark.parametrize(
    ("overrides", "error", "match"),
    [
        # an unknown option of a config group fails at compose time: Hydra names the group and its options
        (["low_level=foo"], MissingConfigException,
         r"(?s)Could not find 'low_level/foo'.*Available options in 'low_level':\s+qlearning\s+value_iteration"),
        (["partition=huge"], MissingConfigException,
         r"(?s)Could not find 'partition/huge'.*Available options in 'partition':.*\bpaper\s+single"),
        (["abstract=nope"], MissingConfigException,
         r"(?s)Could not find 'abstract/nope'.*Available options in 'abstract':\s+.*qlearning"),
        # a key that is not in the config: Hydra names it and says how to add it (then plan() refuses it)
        (["stages.unknown=true"], ConfigCompositionException,
         r"(?s)Could not override 'stages\.unknown'.*\+stages\.unknown=true"),
    ],
    ids=lambda v: " ".join(v) if isinstance(v, list) else None,
)
def test_bad_override_fails_at_compose(compose, overrides, error, match):
    with pytest.raises(error, match=match):
        compose(overrides)


def test_good_config_plans_fast(compose):
    """The default config (m1, the paper partition) passes plan() quickly: it validates, it does not learn."""
    cfg = compose([])
    start = time.thread_time()
    p = ta_torch.app.plan(cfg)
    assert time.thread_time() - start < PLAN_BUDGET_S
    assert p.track.tiles == "SSSLSSSS" and p.partition.n_cells == 100 and p.max_steps == 2000
