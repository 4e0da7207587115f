# The Hydra configs, installed with the package as ``ta_torch.conf`` (see pyproject.toml and ta_torch/config.py).
