"""The ``swarmplan`` command line: the root parser (``main``), the service's own commands
(``serve``, ``demo``, ``mission ...``: ``commands``), startup checks (``preflight``) and the
end-to-end demo (``demo``)."""

from api.cli.main import build_parser, main

__all__ = ["build_parser", "main"]
