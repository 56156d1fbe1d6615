"""``python -m fusionkit`` is the ``fusionkit`` command."""

from fusionkit.cli import main

raise SystemExit(main())
