"""``python -m mission``: the same as the ``mission`` console script."""

from mission.cli import main

raise SystemExit(main())
