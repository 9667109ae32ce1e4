"""``python -m companion.config MODULE:SCHEMA FILE... [--check]``: rewrite (or check) the key comments of
configuration files from the declarations (companion.config.companion:SCHEMA, companion.config.controller:SCHEMA)."""

from companion.config.declare import main

raise SystemExit(main())
