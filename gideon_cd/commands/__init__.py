"""One module per ``gideon-cd`` subcommand (see :mod:`gideon_cd.cli`)."""
