"""The ``pdr`` command: one module per subcommand (``pdr/cli/cmd_<name>.py``)."""
