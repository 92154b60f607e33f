"""Benchmarks against references and peers (``python -m bench`` lists the commands; each starts with
``learn.cli.start_command``)."""
