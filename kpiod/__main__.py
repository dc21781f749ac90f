from kpiod.cli import main

raise SystemExit(main())
