"""Goal spaces (``learn/goals/``), contrastive RL (``learn/crl/``) and what their commands share (``learn/cli.py``,
``learn/host.py``). Importing it changes nothing in the process: a command's set-up happens where the command
starts (``learn.cli.start_command``)."""
