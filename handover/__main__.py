"""``python -m handover``: the same as the ``handover`` console script."""

from handover.entry import main

raise SystemExit(main())
