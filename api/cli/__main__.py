"""``python -m api.cli``: the ``swarmplan`` command."""

from api.cli.main import main

raise SystemExit(main())
