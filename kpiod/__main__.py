"""`python -m kpiod`: the same command line as the `kpiod` script (`kpiod/cli.py`)."""

from kpiod.cli import main

raise SystemExit(main())
