"""`python -m warpsheet` is the `warpsheet` command."""

from warpsheet.cli import main

raise SystemExit(main())
