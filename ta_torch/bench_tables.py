"""The Markdown tables of ``python -m ta_torch.bench``'s results (``markdown``): one table per section it ran."""

from __future__ import annotations

from typing import Any


def _fmt(value: float | None, suffix: str = "") -> str:
    return "-" if value is None else f"{value:,.3g}{suffix}" if value < 1e3 else f"{value:,.0f}{suffix}"


def markdown(results: dict[str, Any]) -> str:
    parts = []
    if "sim" in results or "scalar" in results:
        lines = ["| benchmark | N | eager | torch.compile |", "|---|---:|---:|---:|"]
        for row in results.get("sim", {}).get("results", []):
            lines.append(f"| TrackSim.step on m4, car-steps/s | {row['n']:,} | {_fmt(row['eager_car_steps_per_s'])} "
                         f"| {_fmt(row['compiled_car_steps_per_s'])} |")
        if "scalar" in results:
            lines.append(f"| scalar reference (pure Python), car-steps/s | 1 | "
                         f"{_fmt(results['scalar']['car_steps_per_s'])} | - |")
        if "ratio" in results:
            ratio = results["ratio"]
            lines.append(f"| batched / scalar | {ratio['n']:,} | {_fmt(ratio['eager'], 'x')} "
                         f"| {_fmt(ratio['compiled'], 'x')} |")
        parts.append("\n".join(lines))
    if "interpolation" in results:
        interp = results["interpolation"]
        shape = "x".join(map(str, interp["grid"]))
        parts.append("\n".join([
            (f"| interpolation, {shape} grid, {interp['channels']} channels, {interp['queries']:,} queries, "
             f"{interp['dtype']} | queries/s |"), "|---|---:|",
            f"| ta_torch.grid locate + interpolate | {_fmt(interp['ta_torch_queries_per_s'])} |",
            ("| ta_torch.grid interpolate (corners given) | "
             f"{_fmt(interp['ta_torch_interpolate_only_queries_per_s'])} |"),
            f"| torch.nn.functional.grid_sample | {_fmt(interp['grid_sample_queries_per_s'])} |",
            f"| ratio ta_torch / grid_sample | {_fmt(interp['ratio'], 'x')} |"]))
    if "algorithm1" in results:
        a1 = results["algorithm1"]
        compiled = " (compiled path, numba)" if a1["compiled"] else ""
        parts.append("\n".join([
            f"| Algorithm 1 on m4, {a1['library']} library, {a1['threads']} thread(s) | N | car-steps/s |",
            "|---|---:|---:|",
            f"| AbstractQLearning.learn, explore phase{compiled} | {a1['n']:,} | "
            + f"{_fmt(a1['algorithm1_car_steps_per_s'])} |",
            f"| the same on its torch path (fused.disabled) | {a1['n']:,} | "
            + f"{_fmt(a1['algorithm1_torch_car_steps_per_s'])} |",
            f"| TrackSim.step alone | {a1['n']:,} | {_fmt(a1['sim_car_steps_per_s'])} |",
            f"| Algorithm 1 / simulator | {a1['n']:,} | {_fmt(a1['ratio'], 'x')} |",
            f"| compiled path (numba) / torch path | {a1['n']:,} | {_fmt(a1['compiled_over_torch'], 'x')} |"]))
    if "envs" in results:
        envs = results["envs"]
        parts.append("\n".join([
            f"| ta_torch/Racecar-v0 on m4, {envs['n']:,} cars, {envs['observation']} observation | env steps/s |",
            "|---|---:|",
            f"| RacecarVectorEnv (make_vec, vector_entry_point) | {_fmt(envs['vector_env_steps_per_s'])} |",
            f"| gymnasium.vector.SyncVectorEnv (make_vec, sync) | {_fmt(envs['sync_vector_env_steps_per_s'])} |",
            f"| ratio vector / sync | {_fmt(envs['ratio'], 'x')} |"]))
    ql = results.get("qlearning")
    if ql is not None:
        lines = [f"| Q-learning all-goal update, {ql['domain']}, 4,096 cars | goals | transitions/s |",
                 "|---|---:|---:|"]
        for row in ql["results"]:
            lines.append(f"| bootstrap={row['bootstrap']}, starts={row['starts']} | {row['goals']} "
                         f"| {_fmt(row['transitions_per_s'])} |")
        parts.append("\n".join(lines))
    opts = results.get("options")
    if opts is not None:
        parts.append("\n".join([
            f"| OptionExecutor.act on m4, {opts['n']:,} cars, {opts['goals']} options | car-steps/s |", "|---|---:|",
            f"| successor values (the library's form) | {_fmt(opts['successor_car_steps_per_s'])} |",
            f"| action costs (format 2) | {_fmt(opts['action_costs_car_steps_per_s'])} |",
            f"| ratio successor / action costs (same actions: {opts['same_actions']}) | {_fmt(opts['ratio'], 'x')} |"]))
    vi = results.get("vi")
    if vi is not None:
        head = ("| value iteration, 1 thread | CPU s (sweeps), defaults | CPU s (sweeps), format 2 | format 2 / defaults "
                "| largest value difference |")
        lines = [head, "|---|---:|---:|---:|---:|"]
        for row in vi["results"]:
            lines.append(f"| {row['domain']} | {row['default_cpu_s']:.1f} ({row['default_sweeps']}) "
                         f"| {row['format2_cpu_s']:.1f} ({row['format2_sweeps']}) | {_fmt(row['ratio'], 'x')} "
                         f"| {row['max_abs_diff']:.2g} |")
        parts.append("\n".join(lines))
    ctl = results.get("controller")
    if ctl is not None:
        compiled = ", compiled path (numba)" if ctl["compiled"] else ""
        lines = [(f"| HRL lap controller on {ctl['track']}, {ctl['library']} library, {ctl['threads']} thread(s)"
                  f"{compiled}: {ctl['decisions']} tile entries | CPU ms per decision | / lookahead 0 |"),
                 "|---|---:|---:|"]
        for row in ctl["results"]:
            lines.append(f"| controller.lookahead={row['lookahead']} | {_fmt(1e3 * row['cpu_s_per_decision'])} "
                         f"| {_fmt(row['ratio'], 'x')} |")
        parts.append("\n".join(lines))
    if results.get("sim", {}).get("compile_s") is not None:
        parts.append(f"torch.compile time (all shapes, before timing): {results['sim']['compile_s']:.1f} s")
    return "\n\n".join(parts)
