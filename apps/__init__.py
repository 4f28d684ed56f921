"""The application layer: the `barrierless` command and its subcommands (top of the layers)."""
