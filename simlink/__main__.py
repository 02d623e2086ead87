"""``python -m simlink``: the same as the ``simlink`` console script."""

from simlink.cli import main

raise SystemExit(main())
