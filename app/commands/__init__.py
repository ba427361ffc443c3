"""One module per `headpose` sub-command (discovered by app.cli)."""
