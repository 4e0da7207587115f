"""``python -m ta_torch.report <multirun_dir> [--kind ...] [--baseline PATH ...]`` (``ta_torch.report.cli``)."""

from ta_torch.report.cli import main

if __name__ == "__main__":
    main()
