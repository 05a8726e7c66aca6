"""``python -m handover``: the same as the ``handover`` console script."""

from handover.cli import main

raise SystemExit(main())
