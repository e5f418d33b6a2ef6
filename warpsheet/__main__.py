"""`python -m warpsheet` is the `warpsheet` command."""

from .cli import main

raise SystemExit(main())
