"""`python -m dexdash`: the dexdash command line."""

from dexdash.cli import main

raise SystemExit(main())
