"""One module per ``calib-app`` subcommand (see calib_app/cli.py for the contract)."""
