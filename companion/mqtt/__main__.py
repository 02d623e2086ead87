"""``python -m companion.mqtt``."""

from companion.mqtt.cli import main

raise SystemExit(main())
