"""The paper's evaluations and the demo (``python -m eval.<module>``; each command starts with
``learn.cli.start_command``)."""
