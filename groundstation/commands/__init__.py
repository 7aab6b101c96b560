"""One module per ``groundstation`` subcommand (see cli.py for the contract)."""
