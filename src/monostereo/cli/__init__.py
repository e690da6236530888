"""The command line: typer commands, one module per command (``monostereo tilt`` -> ``tilt.py``)."""
