"""One module per `nmpc-arm` subcommand."""
