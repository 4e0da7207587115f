"""How much precision an option library needs: the HRL laps with its values rounded.

    python -m ta_torch.precision <library.safetensors> [--succ-bits B] [--true-bits B]

loads a (flat, value-iteration) library, rounds its successor values and/or its true costs to multiples of
``2**-B`` steps (what a 16-bit fixed-point table would hold: ``2**-10`` covers 0..64 steps), builds the option model
of every context in memory, and prints the DP's greedy HRL lap on m1-m4 and on the other tracks of
``conf/experiment/transfer.yaml``, as JSON. Without ``--*-bits`` it reports the library as it is. The library file
itself is lossless (``ta_torch.library``); this measures what a lossy one would cost.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
from omegaconf import OmegaConf

from ta_torch.abstract import AbstractDP
from ta_torch.config import CONF_DIR
from ta_torch.domain import GridSpacing
from ta_torch.evaluate import drive
from ta_torch.learners.actions import DEFAULT_CAP
from ta_torch.library import load_library, read_metadata
from ta_torch.option_model import CONTEXTS, build_tables
from ta_torch.option_tables import SuccessorPolicy
from ta_torch.partition import Partition, PseudoReward
from ta_torch.policy import ControllerSettings, HRLController
from ta_torch.track import STANDARD_TRACKS, make_track


def transfer_tracks() -> dict[str, str]:
    """m1-m4 and the other tile strings the transfer experiment sweeps."""
    cfg = OmegaConf.load(Path(CONF_DIR) / "experiment" / "transfer.yaml")
    tiles = cfg.hydra.sweeper.params["track.tiles"].split(",")
    names = {t: n for n, t in STANDARD_TRACKS.items()}
    return {names.get(t.strip(), t.strip()): t.strip() for t in tiles}


def round_to(values: torch.Tensor, bits: int) -> None:
    """Round ``values`` in place to multiples of ``2**-bits``, leaving the cap (nodes that reach no terminal)."""
    step = 2.0 ** -bits
    finite = values < DEFAULT_CAP - 1
    values[finite] = torch.round(values[finite] / step) * step


def laps(path: Path, succ_bits: int | None = None, true_bits: int | None = None) -> dict[str, int | None]:
    meta = read_metadata(path)
    spacing = GridSpacing(**json.loads(meta["spacing"]))
    partition = Partition(**json.loads(meta["partition"]))
    library = load_library(path, spacing, partition, PseudoReward(**json.loads(meta["pseudo_reward"])),
                           json.loads(meta["learner"]), lazy=False)
    for opts in library.sets.values():
        if not isinstance(opts.policy, SuccessorPolicy):
            raise SystemExit(f"{path} is not a flat value-iteration library (its policy is {opts.policy.form})")
        if succ_bits is not None:
            round_to(opts.policy.succ.values, succ_bits)
        if true_bits is not None:
            round_to(opts.v_true.values, true_bits)
    dp = AbstractDP()
    models = {c: model for c, (model, _) in build_tables(library, dp.model_settings, CONTEXTS).items()}
    out = {}
    for name, tiles in transfer_tracks().items():
        track = make_track(tiles, name=name)
        policy = dp.learn(track, library, model=models).policy
        lap = drive(track, HRLController(policy, dp.option_step_limit, ControllerSettings.argmin()), "hrl", 2000)
        out[name] = lap.steps
    return out


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(prog="python -m ta_torch.precision", description=__doc__.split("\n")[0])
    parser.add_argument("library", type=Path)
    parser.add_argument("--succ-bits", type=int, default=None, help="round successor values to 2**-B steps")
    parser.add_argument("--true-bits", type=int, default=None, help="round true costs to 2**-B steps")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    result = {"succ_bits": args.succ_bits, "true_bits": args.true_bits,
              "laps": laps(args.library, args.succ_bits, args.true_bits)}
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
