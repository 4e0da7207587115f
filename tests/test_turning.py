"""The turning ratio of a lap (``ta_torch.turning``) against hand-computed laps."""

from __future__ import annotations

import json
import math

import pytest

from ta_torch.turning import lost_steps, main, turning_ratio

D = math.radians(10)


def _lap(track: str, headings: list[float], finished: bool = True) -> dict:
    return {"track": track, "policy": "hrl", "states": [[0.0, 0.0, h, 0.1, 0] for h in headings],
            "actions": [4] * (len(headings) - 1), "finished": finished, "steps": len(headings) - 1}


def test_turning_ratio_counts_every_degree_and_wraps_at_pi():
    assert turning_ratio(_lap("SSLSS", [0.0] * 3 + [k * D for k in range(10)])) == pytest.approx(1.0)
    # a weave of 10 degrees out and back on a straight adds 20 degrees to the one turn's 90
    weave = [0.0, D, 0.0] + [k * D for k in range(10)]
    assert turning_ratio(_lap("SSLSS", weave)) == pytest.approx(110 / 90)
    # crossing from 170 to -170 degrees is a 20 degree turn, not 340
    assert turning_ratio(_lap("SLS", [17 * D, -17 * D])) == pytest.approx(20 / 90)


def test_turning_command_groups_finished_laps_by_an_override(tmp_path, capsys):
    for tie, weave in (("0", 2 * D), ("0.25", 0.0)):
        folder = tmp_path / f"{tie}_controller.centre_tie={tie},track=m1" / "trajectories"
        folder.mkdir(parents=True)
        (folder / "hrl.json").write_text(json.dumps(_lap("SL", [0.0, weave, 0.0] + [k * D for k in range(10)])))
    lost = tmp_path / "2_controller.centre_tie=9,track=m1" / "trajectories"
    lost.mkdir(parents=True)
    (lost / "hrl.json").write_text(json.dumps(_lap("SL", [0.0, 1.0], finished=False)))  # not finished: skipped
    out = main([str(tmp_path), "--by", "controller.centre_tie"])
    assert set(out) == {("hrl", "0"), ("hrl", "0.25")}
    assert out[("hrl", "0")]["turning"] == pytest.approx(130 / 90) and out[("hrl", "0.25")]["turning"] == 1.0
    assert "| hrl | 0.25 | 1 | 1.000 |" in capsys.readouterr().out
    two = main([str(tmp_path), "--by", "controller.centre_tie,track"])
    assert set(two) == {("hrl", "0 / m1"), ("hrl", "0.25 / m1")}


def test_lost_steps_are_counted_in_the_tile_where_they_are_taken(tmp_path, capsys):
    def lap(policy: str, tiles_of_steps: list[int]) -> dict:
        states = [[0.0, 0.0, 0.0, 0.4, k] for k in tiles_of_steps]
        return {"track": "SLSSSS", "policy": policy, "states": states, "actions": [5] * (len(states) - 1),
                "finished": True, "steps": len(states) - 1}
    flat = lap("flat", [0, 0, 1, 1, 1, 2, 2, 3, 3, 4, 4, 5, 5, 5])
    hrl = lap("hrl", [0, 0, 0, 1, 1, 1, 2, 2, 3, 3, 3, 4, 4, 4, 5, 5, 5])  # +1 before the turn, +1 on tiles 3, 4
    assert lost_steps(hrl, flat) == {"turns": 0, "straights 1-2 after a turn": 1, "other straights": 2}
    folder = tmp_path / "run" / "trajectories"
    folder.mkdir(parents=True)
    (folder / "hrl.json").write_text(json.dumps(hrl))
    (folder / "flat.json").write_text(json.dumps(flat))
    assert main([str(tmp_path), "--lost-steps"]) == {"run": lost_steps(hrl, flat)}
    assert "| run | 0 | 1 | 2 | 3 |" in capsys.readouterr().out
    with pytest.raises(ValueError, match="different tracks"):
        lost_steps(hrl, {**flat, "track": "SL"})
