"""kpiod subcommands: one module per job (add_arguments, run)."""
